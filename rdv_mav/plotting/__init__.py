"""Figures (needs the ``plots`` extra: ``pip install 'rdv-mav[plots]'``)."""

from rdv_mav.plotting.figure3 import draw_run_figures, plot_figure3, require_matplotlib

__all__ = ["draw_run_figures", "plot_figure3", "require_matplotlib"]
