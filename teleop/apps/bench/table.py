"""The bench's shared rows: where the scenarios are, the table of speed targets printed at the end
(each target with the figure this run measured), and the formats several groups' rows share."""

from pathlib import Path

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
TEST_B = SCENARIOS / "test_b.toml"

# The speed targets (issue 15), each with the figure this run measured: printed as a table at the end.
RESULTS: list[tuple[str, str, str, bool]] = []


def target(figure: str, value: float, target: float, unit: str, fmt: str = ".2f") -> None:
    RESULTS.append((figure, f"{value:{fmt}} {unit}", f"<= {target:{fmt}} {unit}", value <= target))


def target_at_least(figure: str, value: float, target: float, unit: str, fmt: str = ".2f") -> None:
    RESULTS.append((figure, f"{value:{fmt}} {unit}", f">= {target:{fmt}} {unit}", value >= target))


def print_targets() -> None:
    """The table of targets, one row each: the figure, what this run measured, the target, met."""
    if not RESULTS:
        return
    width = max(len(r[0]) for r in RESULTS)
    print("\ntargets:")
    for figure, got, target, met in RESULTS:
        verdict = "" if target == "-" else "met" if met else "MISSED"
        print(f"  {figure:<{width}}  {got:>12}  {target:>14}  {verdict}")



def fmt(p: dict) -> str:
    return f"p50 {p['p50']:.3f} / p99 {p['p99']:.3f} / max {p['max']:.3f} ms"



def disk_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6
