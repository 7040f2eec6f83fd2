"""Figures, drawn with matplotlib's non-interactive Agg backend (no screen needed)."""

import matplotlib

matplotlib.use("Agg")


def save_figure(fig, path, dpi: int = 110, tight: bool = True):
    """Lay out (unless ``tight`` is False), write and close a figure; return its path.

    Written atomically (io_safety.AtomicFile: a temporary name in the same folder, renamed when
    complete); the format is the file's suffix (png without one).
    """
    from pathlib import Path

    import matplotlib.pyplot as plt

    from ..io_safety import AtomicFile

    path = Path(path)
    try:
        if tight:
            fig.tight_layout()
        with AtomicFile(path, binary=True) as handle:
            fig.savefig(handle, format=path.suffix.lstrip(".").lower() or "png", dpi=dpi)
    finally:
        plt.close(fig)
    return path
