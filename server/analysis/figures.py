"""The distribution of ranks per condition as stacked bars (the paper's preference figure).

matplotlib with the Agg backend (no display); PNG and SVG with fixed metadata so the SVG is
byte-reproducible.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from server.analysis.tables import ordinal


def rank_distribution_figure(
    ranking: dict[str, Any], out_base: Path, title: str | None = None
) -> list[Path]:
    """Write `out_base`.png and .svg: per condition (x, in Borda order) a bar of height n,
    stacked by how many participants gave each rank (1st at the bottom).

    `ranking` is one entry of summary["rankings"] (uses `order`, `k`, `n`, `rank_counts`).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conditions = list(ranking["order"])
    k = int(ranking["k"])
    counts = ranking["rank_counts"]
    colours = matplotlib.colormaps["viridis"]
    with plt.rc_context({"svg.hashsalt": "socnav-analysis", "font.size": 10}):
        fig, ax = plt.subplots(figsize=(1.1 * len(conditions) + 2.4, 3.6), dpi=150)
        bottom = [0] * len(conditions)
        for place in range(k):
            heights = [counts[c][place] for c in conditions]
            colour = colours(place / max(k - 1, 1))
            bars = ax.bar(
                conditions,
                heights,
                bottom=bottom,
                color=colour,
                edgecolor="white",
                label=ordinal(place + 1),
            )
            for bar, h in zip(bars, heights, strict=True):
                if h:
                    luminance = 0.299 * colour[0] + 0.587 * colour[1] + 0.114 * colour[2]
                    ax.text(
                        bar.get_x() + bar.get_width() / 2,
                        bar.get_y() + h / 2,
                        str(h),
                        ha="center",
                        va="center",
                        fontsize=8,
                        color="black" if luminance > 0.5 else "white",
                    )
            bottom = [b + h for b, h in zip(bottom, heights, strict=True)]
        ax.set_ylabel("participants")
        ax.set_ylim(0, max(int(ranking["n"]), 1))
        ax.set_title(title or f"Distribution of {ranking.get('label', 'ranking')} ranks")
        ax.legend(title="rank", bbox_to_anchor=(1.01, 1), loc="upper left", frameon=False)
        ax.spines[["top", "right"]].set_visible(False)
        fig.tight_layout()
        paths = [out_base.with_suffix(".png"), out_base.with_suffix(".svg")]
        fig.savefig(paths[0], metadata={"Software": None})
        fig.savefig(paths[1], metadata={"Date": None, "Creator": None})
        plt.close(fig)
    return paths
