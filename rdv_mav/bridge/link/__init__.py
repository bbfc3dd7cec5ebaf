"""The bridge's links: its clocks (``clock.py``), what goes out (``outbox.py``) and, beside them in
rdv_mav/bridge/, the sockets and autopilot authority (``links.py``, ``connection.py``) and the
neighbour link's checks (``neighbour_link.py``)."""
