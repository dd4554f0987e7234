"""`python -m shunjun_drake.calibration sign FILE...`: re-sign calibration files.

After a deliberate hand edit (or to upgrade a complete version-1 file): the
content is checked as a load checks it, then written back in the canonical
form with a new ``content_sha256`` line (calibration/io.py).
"""

import argparse
import sys

from shunjun_drake.calibration.io import sign_calibration
from shunjun_drake.errors import ShunjunError


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m shunjun_drake.calibration",
                                description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sign", help="check a calibration YAML and write it back signed")
    s.add_argument("files", nargs="+", help="calibration YAML files")
    args = p.parse_args(argv)
    for name in args.files:
        try:
            print(f"signed {sign_calibration(name)}")
        except ShunjunError as e:
            print(f"error: {e}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
