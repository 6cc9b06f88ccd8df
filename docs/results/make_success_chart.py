"""Draw docs/results/success.png, the README's success chart, from docs/results/success.json.

The numbers are the shipped checkpoint's measured success per task (their source is named in the JSON file);
this script only draws them. It needs matplotlib, which the package does not depend on:

    pip install matplotlib && python docs/results/make_success_chart.py
"""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent


def main() -> None:
    data = json.loads((HERE / "success.json").read_text())
    tasks, series = data["tasks"], data["series"]
    width = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(9, 3.6), dpi=100)
    for k, s in enumerate(series):
        xs = [i + (k - (len(series) - 1) / 2) * width for i in range(len(tasks))]
        label = f"{s['label']}: mean {s['mean']:.1f} ± {s['std']:.1f}%"
        bars = ax.bar(xs, s["success"], width, label=label, color=["#3b6ea8", "#e69138"][k % 2])
        ax.bar_label(bars, fmt="%.1f", fontsize=6.5, padding=1)
    ax.axhline(50, color="grey", lw=0.8, ls="--")
    ax.set_xticks(range(len(tasks)), [t.replace("_", "_\n", 1) for t in tasks], fontsize=7.5)
    ax.set_ylim(0, 125)
    ax.set_ylabel("success %")
    ax.set_yticks(range(0, 101, 20))
    ax.set_title(data["title"], fontsize=10)
    ax.legend(fontsize=8, loc="upper center", ncol=2, frameon=False)
    ax.spines[["top", "right"]].set_visible(False)
    fig.tight_layout()
    fig.savefig(HERE / "success.png")
    print(HERE / "success.png")


if __name__ == "__main__":
    main()
