"""Figures (needs the ``plots`` extra: ``pip install 'rdv-mav[plots]'``).

The figure functions are imported on first use (they need numpy): ``rdv-mav --help`` imports
:mod:`.cli` only (issue 21, D122)."""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rdv_mav.plotting.figure3 import draw_run_figures, plot_figure3, require_matplotlib

__all__ = ["draw_run_figures", "plot_figure3", "require_matplotlib"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from rdv_mav.plotting import figure3

        return getattr(figure3, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
