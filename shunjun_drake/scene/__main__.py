"""`python -m shunjun_drake.scene`: rewrite the generated model files under models/."""

from shunjun_drake.scene.models import write_generated_models


def main() -> int:
    for path in write_generated_models():
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
