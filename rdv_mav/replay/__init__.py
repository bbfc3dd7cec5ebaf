"""Offline use of ``.tlog`` files (docs/replay.md): robust reading (:mod:`.reader`), summaries
(:mod:`.summary`), re-emission over UDP with the recorded timing (:mod:`.play`), and bit-exact
re-execution of the product's bridge logs (:mod:`.reexec`). ``rdv-mav replay`` is :mod:`.cli`."""

from rdv_mav.replay.reader import PayloadDecoder, ReadStats, TlogReader, TlogRecord, message_table

__all__ = ["PayloadDecoder", "ReadStats", "TlogReader", "TlogRecord", "message_table"]
