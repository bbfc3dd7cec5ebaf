"""The entry points by name: each a ``run_one(data)`` plus what the mutator knows about it.
A new entry is one more :class:`Entry` in :data:`ENTRIES` and its seeds in rdv_mav/fuzz/seeds.py."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache


@dataclass(frozen=True)
class Entry:
    name: str
    run: str  # "module:function", imported when first used (atheris instruments it then)
    msgids: tuple[int, ...] = ()  # the messages its handler handles
    text: bool = False
    about: str = ""

    def run_one(self) -> Callable[[bytes], None]:
        mod, fn = self.run.split(":")
        import importlib

        return getattr(importlib.import_module(mod), fn)


# message ids: HEARTBEAT 0, SYSTEM_TIME 2, PARAM_REQUEST_READ 20, PARAM_REQUEST_LIST 21, PARAM_VALUE 22,
# PARAM_SET 23, ATTITUDE_QUATERNION 31, LOCAL_POSITION_NED 32, GPS_GLOBAL_ORIGIN 49, SET_ATTITUDE_TARGET 82,
# HIGHRES_IMU 105, RADIO_STATUS 109, TIMESYNC 111, SET_ACTUATOR_CONTROL_TARGET 140, STATUSTEXT 253,
# SETUP_SIGNING 256, COMMAND_INT 75, COMMAND_LONG 76, COMMAND_ACK 77; RDV_NEIGHBOUR_STATE and RDV_BRIDGE_TICK
def _rdv() -> tuple[int, ...]:
    from rdv_mav.mavlink import dialect as m

    return (m.MAVLink_rdv_neighbour_state_message.id, m.MAVLink_rdv_bridge_tick_message.id)


_BRIDGE_IN = (0, 2, 22, 31, 32, 49, 77, 105, 109, 111, 253, 256)
_SITL_IN = (0, 20, 21, 23, 75, 76, 82, 109, 111, 140, 256)

ENTRIES: dict[str, Entry] = {
    e.name: e
    for e in (
        Entry("sitl", "rdv_mav.fuzz.sitl_entry:run_sitl", _SITL_IN, about="sim.server.Sitl.handle_datagram"),
        Entry("bridge_autopilot", "rdv_mav.fuzz.bridge_entry:run_autopilot", _BRIDGE_IN,
              about='rdv_mav.bridge.daemon.Bridge.feed(data, addr, "ap")'),
        Entry("bridge_neighbour", "rdv_mav.fuzz.bridge_entry:run_neighbour", _BRIDGE_IN,
              about="rdv_mav.bridge.daemon.Bridge._neighbour_datagram"),
        Entry("link_proxy", "rdv_mav.fuzz.io_entries:run_proxy", _BRIDGE_IN + _SITL_IN,
              about="rdv_mav.link.proxy.LinkProxy._from_clients / _from_target"),
        Entry("tlog_reader", "rdv_mav.fuzz.io_entries:run_tlog", _BRIDGE_IN + _SITL_IN,
              about="rdv_mav.mavlink.tlog.iter_tlog, rdv_mav.replay.reader.TlogReader"),
        Entry("config_reader", "rdv_mav.fuzz.io_entries:run_config", (), text=True,
              about="rdv_mav.scenarios.load.load_scenario + parse_bridge + parse_sitl"),
        Entry("stream_parser", "rdv_mav.fuzz.stream_entry:run_stream", _BRIDGE_IN,
              about="rdv_mav.bridge.link.stream.StreamParser.feed (serial and TCP autopilot links)"),
    )
}


@lru_cache(maxsize=None)
def mutator_spec(name: str):
    from rdv_mav.fuzz import common as C
    from rdv_mav.fuzz.seeds import all_seeds
    from rdv_mav.fuzz.sequence import MutatorSpec

    e = ENTRIES[name]
    seeds = list(all_seeds()[name].values())
    if e.text:
        from rdv_mav.fuzz.io_entries import mutate_config_text

        return MutatorSpec([], seeds, text=True, text_mutator=mutate_config_text)
    msgids = list(e.msgids) + list(_rdv())
    return MutatorSpec(msgids, seeds, key_for=C.key_for_frame, sysids=(2, 1, 3, 200))
