"""Figures, drawn with matplotlib's non-interactive Agg backend (no screen needed)."""

import matplotlib

matplotlib.use("Agg")
