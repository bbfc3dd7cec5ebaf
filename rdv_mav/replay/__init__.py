"""Offline use of ``.tlog`` files (docs/replay.md): robust reading (:mod:`.reader`), summaries
(:mod:`.summary`), re-emission over UDP with the recorded timing (:mod:`.play`), and bit-exact
re-execution of the product's bridge logs (:mod:`.reexec`). ``rdv-mav replay`` is :mod:`.cli`.

The reader's names are imported on first use (it loads the MAVLink dialect, a quarter of a
second): ``rdv-mav --help`` imports :mod:`.cli` only (issue 21, D122)."""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rdv_mav.replay.reader import PayloadDecoder, ReadStats, TlogReader, TlogRecord, message_table

__all__ = ["PayloadDecoder", "ReadStats", "TlogReader", "TlogRecord", "message_table"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from rdv_mav.replay import reader

        return getattr(reader, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
