"""The scenarios the estimator benchmarks score on: the shipped paper and the three validation scenarios."""

from pathlib import Path

HERE = Path(__file__).resolve().parent
SCENARIOS = {
    "paper": "paper",
    "val_timing": str(HERE / "scenarios" / "val_timing.toml"),
    "val_noisy": str(HERE / "scenarios" / "val_noisy.toml"),
    "val_quiet": str(HERE / "scenarios" / "val_quiet.toml"),
}
