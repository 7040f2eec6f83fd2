"""Figures, drawn with matplotlib's non-interactive Agg backend (no screen needed)."""

import matplotlib

matplotlib.use("Agg")


def save_figure(fig, path, dpi: int = 110, tight: bool = True):
    """Lay out (unless ``tight`` is False), write and close a figure; return its path."""
    from pathlib import Path

    import matplotlib.pyplot as plt

    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path)
