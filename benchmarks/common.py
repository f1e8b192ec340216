"""Shared helpers of the benchmarks: argument parsing, timing, output files."""

from __future__ import annotations

import argparse
import os
import platform
import time
from datetime import date
from pathlib import Path

import numpy as np
import pandas as pd


def parse(description: str) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="small sizes only (a smoke test)")
    p.add_argument("--out", default=str(Path(__file__).parent / "out"))
    return p.parse_args()


def best_of(fn, *args, repeat: int = 3, enough: float = np.inf, **kwargs) -> tuple[float, object]:
    """Best wall time of ``repeat`` calls ``fn(*args, **kwargs)`` (seconds) and the last result.

    Stops repeating once a call took more than ``enough`` seconds (slow cases are timed once).
    """
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t0)
        if best > enough:
            break
    return best, out


def machine() -> str:
    return (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, {date.today().isoformat()}"
    )


def markdown(df: pd.DataFrame) -> str:
    """A GitHub markdown table (4 significant digits), without the optional tabulate dependency."""

    def cell(x):
        return f"{x:.4g}" if isinstance(x, float) else str(x)

    lines = ["| " + " | ".join(map(str, df.columns)) + " |", "|" + "---|" * df.shape[1]]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def write(df: pd.DataFrame, out: str, name: str, *, title: str, x=None, y=None, hue=None) -> None:
    """Write ``name.csv``, ``name.md`` and (with x and y) a log-log plot ``name.png``."""
    o = Path(out)
    o.mkdir(parents=True, exist_ok=True)
    df.to_csv(o / f"{name}.csv", index=False)
    md = [f"# {title}", "", f"Machine: {machine()}", "", markdown(df)]
    (o / f"{name}.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    if x and y:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        groups = df.groupby(hue, sort=False) if hue else [("", df)]
        for label, g in groups:
            label = " ".join(map(str, label)) if isinstance(label, tuple) else label
            ax.loglog(g[x], g[y], "o-", label=label, ms=3)
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(title, fontsize=9)
        if hue:
            ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        fig.savefig(o / f"{name}.png", dpi=110, metadata={"Software": None})
        plt.close(fig)
    print(df.to_string(index=False))
    print(f"wrote {o / name}.csv/.md" + ("/.png" if x else ""))
