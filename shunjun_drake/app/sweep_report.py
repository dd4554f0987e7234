"""What a sweep found: its figures (`summarize`), a results table (`table`) and a plot of
the hit rate by technique and placement (`plot_hit_rates`).

A strike is *asked* when the selector chose it, *made* when the planner planned it;
``valid_hit_rate`` is the valid hits over the strikes made (the issue's figure),
``hit_rate`` over the strikes asked (an unplanned strike counts as a miss there).
"""

from __future__ import annotations

import collections
import math
from pathlib import Path

from matplotlib.figure import Figure

from shunjun_drake.atomic import atomic_path
from shunjun_drake.rules import TECHNIQUE_TARGET

#: The strike results a bout line can hold (hits.StrikeOutcome's, and unplanned).
RESULTS = ("valid_hit", "wrong_part", "foul", "miss", "unplanned")


def _rate(num: int, den: int) -> float | None:
    return round(num / den, 4) if den else None


def unstruck_targets(line: dict) -> list[str]:
    """The targets a bout's camera saw that none of its valid hits struck."""
    struck = {TECHNIQUE_TARGET.get(s["technique"]) for s in line.get("strikes", ())
              if s["result"] == "valid_hit"}
    return sorted(set(line.get("targets_seen", ())) - struck)


def summarize(lines: list[dict], techniques, *, wall_s: float, ran: int, workers: int) -> dict:
    """The sweep's figures from its bout lines (JSON-ready)."""
    bouts = [line for line in lines if not line.get("error")]
    counts = collections.Counter()
    by_technique = {k: collections.Counter() for k in techniques}
    by_placement: dict[int, collections.Counter] = {}
    by_speed: dict[float, collections.Counter] = {}
    for line in bouts:
        place = by_placement.setdefault(line["placement"], collections.Counter())
        speed = by_speed.setdefault(line.get("speed_m_s", 0.0), collections.Counter())
        for s in line["strikes"]:
            for c in (counts, by_technique.setdefault(s["technique"], collections.Counter()),
                      place, speed):
                c[s["result"]] += 1
                c["asked"] += 1
                c["made"] += s["planned"]
    return {
        "bouts": len(lines),
        "bout_errors": len(lines) - len(bouts),
        "strikes_asked": counts["asked"],
        "strikes_made": counts["made"],
        **{k: counts[k] for k in RESULTS},
        "valid_hit_rate": _rate(counts["valid_hit"], counts["made"]),
        "hit_rate": _rate(counts["valid_hit"], counts["asked"]),
        # Bouts in which every technique landed a valid hit at least once.
        "bouts_every_technique_hit": sum(1 for line in bouts if not line["never_hit"]),
        # Bouts in which every target the camera saw was struck validly at least once
        # (by any technique at it: a tsuki strikes the men) -- the figure.
        "bouts_every_target_hit": sum(1 for line in bouts if not unstruck_targets(line)),
        "unstruck_targets": dict(sorted(collections.Counter(
            k for line in bouts for k in unstruck_targets(line)).items())),
        "targets_missed": sum(len(line["targets_missed"]) for line in bouts),
        "by_technique": {k: {"asked": c["asked"], "valid_hit": c["valid_hit"],
                             "hit_rate": _rate(c["valid_hit"], c["asked"])}
                         for k, c in by_technique.items()},
        "by_placement": {str(p): _rate(c["valid_hit"], c["asked"])
                         for p, c in sorted(by_placement.items())},
        # The opponent's speed [m/s] -> valid hits of the strikes made (aborted ones are not).
        "by_speed": {f"{v:g}": {"made": c["made"], "valid_hit_rate": _rate(c["valid_hit"],
                                                                            c["made"]),
                                "fouls": c["foul"], "aborted": c["aborted"]}
                     for v, c in sorted(by_speed.items())},
        "bouts_run": ran,
        "workers": workers,
        "wall_s": round(wall_s, 1),
        "bouts_per_minute": round(60.0 * ran / wall_s, 2) if ran and wall_s > 0 else None,
    }


def table(lines: list[dict], techniques) -> str:
    """The results by technique: strikes asked, each result, the hit rate."""
    rows = []
    for k in techniques:
        c = collections.Counter(s["result"] for line in lines for s in line.get("strikes", [])
                                if s["technique"] == k)
        asked = sum(c.values())
        rate = f"{c['valid_hit'] / asked:.2f}" if asked else "-"
        rows.append((k, asked, *(c[r] for r in RESULTS), rate))
    header = ("technique", "asked", *RESULTS, "hit rate")
    widths = [max(len(str(r[i])) for r in rows + [header]) for i in range(len(header))]
    fmt = lambda r: "  " + "  ".join(str(v).rjust(w) for v, w in zip(r, widths))  # noqa: E731
    errors = [line for line in lines if line.get("error")]
    tail = [f"  {len(errors)} bout(s) failed: {errors[0]['key']}: {errors[0]['error']}"] if errors \
        else []
    return "\n".join([fmt(header), *map(fmt, rows), *tail])


def plot_hit_rates(lines: list[dict], techniques, path: str | Path) -> Path:
    """A heat map of the hit rate per technique and placement (blank: never asked) and
    the hit rate per technique over the sweep, saved (PNG, written whole) at path."""
    placements = sorted({line["placement"] for line in lines})
    grid = [[math.nan] * len(placements) for _ in techniques]
    overall = []
    for i, k in enumerate(techniques):
        valid = asked = 0
        for j, p in enumerate(placements):
            strikes = [s for line in lines if line["placement"] == p
                       for s in line.get("strikes", []) if s["technique"] == k]
            hits = sum(s["result"] == "valid_hit" for s in strikes)
            if strikes:
                grid[i][j] = hits / len(strikes)
            valid, asked = valid + hits, asked + len(strikes)
        overall.append(valid / asked if asked else 0.0)
    fig = Figure(figsize=(10, 3.5))
    ax, bx = fig.subplots(1, 2, width_ratios=[3, 1])
    image = ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    ax.set_yticks(range(len(techniques)), labels=list(techniques))
    ax.set_xticks(range(len(placements)), labels=[str(p) for p in placements])
    ax.set_xlabel("placement")
    ax.set_title("hit rate by technique and placement")
    fig.colorbar(image, ax=ax, fraction=0.04)
    bx.barh(range(len(techniques)), overall, color="tab:green")
    bx.set_yticks(range(len(techniques)), labels=list(techniques))
    bx.invert_yaxis()
    bx.set_xlim(0.0, 1.0)
    bx.set_title("over the sweep")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    return Path(path)
