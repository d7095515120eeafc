"""The one place figures are written (headless Matplotlib, same size and resolution everywhere)."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (servers and CI have no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Any, path: Path, legend_ax: Any = None, dpi: int = 110) -> Path:
    """Add a small legend to ``legend_ax`` (if given), lay out, write ``path`` and free the figure."""
    if legend_ax is not None:
        legend_ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    pyplot().close(fig)
    return path
