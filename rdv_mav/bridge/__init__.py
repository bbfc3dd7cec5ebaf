"""The per-vehicle bridge daemon (``rdv-mav bridge``): docs/bridge.md."""
