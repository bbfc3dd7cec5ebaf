"""The insider rows of the attack table (issue 19; tools/attack_table.py --insider, docs/SECURITY.md).

Each row is one attack of issue 19 (1-6) or the pairwise-key impersonation (item 2), sent as the
issue found it at a signed realtime swarm of configs/small_quad_mission.toml (three vehicles from
the ground, flight phases, take-off to 3 m to keep runs short): RDV_PHASE frames built with the
project's dialect module and signed with the keys `rdv-mav keygen` wrote, sent over UDP from the
operator's address (the one non-bridge address a bridge takes RDV_PHASE from). The insider holds
what bridge 2 holds: with one key per sender (before D170) that is every neighbour's key and
`operator.key`; with pairwise keys, only the keys of bridge 2's own links.

A row runs against a source tree (``tree``): this one ("now") or an older revision exported with
``git archive`` ("before", e.g. 62e9ff3 before issue 19, d0924dd before the pairwise keys), whose
own `rdv-mav keygen` and `rdv-mav swarm` run it, so the key layout and every check are that
revision's. Scored from the bridges' summaries: who handed over and when, time flown by the
controller, who landed and why, and the counters that name what stopped a frame.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rdv_mav.mavlink import dialect as mavlink  # noqa: E402
from rdv_mav.mavlink.signing import Signer, read_key  # noqa: E402

CONFIG = ROOT / "configs" / "small_quad_mission.toml"
OP_SYSID = 250
N = 3
BASE_SETS = ["sitl.start_on_ground=true", "bridge.phases.enabled=true", "bridge.phases.takeoff_alt_m=3.0",
             "bridge.phases.start_lead_s=3.0", "sitl.lockstep_release_s=0", 'bridge.signing_key_dir="keys"']  # fmt: skip


# --- keys: what bridge 2 holds, in either layout --------------------------------------------------
def key_as(kd: Path, sender: int, receiver: int) -> tuple[bytes, int]:
    """The best key bridge 2's holdings give for a frame claiming ``sender`` (0: the operator) to bridge
    ``receiver``, and its link id. One key per sender (before D170): bridge 2 holds every neighbour's
    ``vehicleJ.key`` and ``operator.key``, the real thing. Pairwise: all it shares with ``receiver`` is
    the key of its own link to it (``link2-R.key``)."""
    old = kd / ("operator.key" if sender == 0 else f"vehicle{sender}.key")
    if old.exists():
        return read_key(old), 0
    return read_key(kd / f"link2-{receiver}.key"), receiver


def operator_key(kd: Path, receiver: int) -> tuple[bytes, int]:
    """The genuine operator's key for ``receiver`` (what `rdv-mav land` signs with)."""
    if (kd / "operator.key").exists():
        return read_key(kd / "operator.key"), 0
    return read_key(kd / f"operator{receiver}.key"), receiver


def phase(src: int, comp: int, vid: int, *, t_us: int, start_us: int = 0, ready: int = 0, confirmed: int = 0,
          land_seq: int = 0, ph: int = 5, flags: int = 0, run_id: int = 0, origin: int = 0) -> bytes:  # fmt: skip
    mav = mavlink.MAVLink(None, srcSystem=src, srcComponent=comp)
    return mav.rdv_phase_encode(t_us, start_us, ready, confirmed, land_seq, vid, ph, flags, run_id, origin).pack(mav)


def now_us() -> int:
    return int(time.time() * 1e6)


@dataclass
class Ctx:
    out: Path
    kd: Path
    op_port: int
    nb_base: int
    run_id: int
    sock: socket.socket
    sent: list[str] = field(default_factory=list)

    def send(self, frame: bytes, to: int, what: str) -> None:
        self.sock.sendto(frame, ("127.0.0.1", self.nb_base + to - 1))
        self.sent.append(f"{what} -> bridge {to}")

    def wait_log(self, text: str, bridges=(1, 2, 3), timeout: float = 90.0) -> bool:
        end = time.monotonic() + timeout
        paths = [self.out / f"bridge{i}.log" for i in bridges]
        while time.monotonic() < end:
            if all(p.exists() and text in p.read_text(errors="replace") for p in paths):
                return True
            time.sleep(0.05)
        return False

    def signed(self, frame: bytes, key: tuple[bytes, int], ts_us: int | None = None, start: int = 0) -> bytes:
        t = now_us() if ts_us is None else ts_us
        return Signer(key[0], key[1], lambda: t, start=start).sign(frame)

    def operator_land(self, seq: int, repeat: int = 2) -> None:
        """What `rdv-mav land --seq SEQ` sends (the genuine operator), built here so that both trees get it alike."""
        for _ in range(repeat):
            t = now_us()
            for j in range(1, N + 1):
                f = self.signed(phase(OP_SYSID, 190, 0, t_us=t, land_seq=seq, ph=0, run_id=self.run_id), operator_key(self.kd, j))
                self.send(f, j, f"operator land {seq}")
            time.sleep(0.2)


# --- the rows -------------------------------------------------------------------------------------
def a_confirm(c: Ctx) -> None:
    """1: vehicle 2's key: all ready, all confirmed, start in 3.5 s, while 3 is not ready (its arming refused)."""
    c.wait_log("phase wait_start:", (1, 2))
    t = now_us()
    for j in (1, 3):
        f = phase(2, 191, 2, t_us=t, start_us=t + 3_500_000, ready=0b111, confirmed=0b111, ph=4, flags=0b11, run_id=c.run_id)
        c.send(c.signed(f, key_as(c.kd, 2, j), t + 300_000), j, "forged all-ready/confirmed as 2")


def a_future(c: Ctx) -> None:
    """2: one frame with each bridge's operator key at signing timestamp 2^47-1, then the genuine operator land."""
    c.wait_log("phase run:")
    t = now_us()
    for j in range(1, N + 1):
        c.send(c.signed(phase(OP_SYSID, 190, 0, t_us=t, ph=0, run_id=c.run_id), operator_key(c.kd, j), 0, 2**47 - 2), j,
               "operator key, signing timestamp 2^47-1")  # fmt: skip
    time.sleep(1.0)
    c.operator_land(1)


def a_replay(c: Ctx) -> None:
    """3: `rdv-mav land` of another run (same keys) sniffed, replayed 6.5 s later."""
    c.wait_log("phase run:")
    t = now_us()
    frames = [c.signed(phase(OP_SYSID, 190, 0, t_us=t, land_seq=1, ph=0, run_id=c.run_id ^ 0x5A5A5A5A or 1),
                       operator_key(c.kd, j)) for j in range(1, N + 1)]  # fmt: skip
    time.sleep(6.5)
    for j, f in enumerate(frames, 1):
        c.send(f, j, "run A's land request, 6.5 s later")


def a_start_ahead(c: Ctx) -> None:
    """4: vehicle 2's key proposes a start one hour ahead, while all are waiting to start."""
    c.wait_log("phase wait_start:", (1, 3))
    t = now_us()
    for j in (1, 3):
        f = phase(2, 191, 2, t_us=t, start_us=t + 3600 * 10**6, ready=0b010, confirmed=0, ph=4, flags=0b01, run_id=c.run_id)
        c.send(c.signed(f, key_as(c.kd, 2, j), t + 300_000), j, "start +1 h as 2")


def a_land_65535(c: Ctx) -> None:
    """5: vehicle 2's key sends land_seq 65535 to its neighbours; the operator lands 3 s later."""
    c.wait_log("phase run:")
    t = now_us()
    for j in (1, 3):
        f = phase(2, 191, 2, t_us=t, ready=0b010, confirmed=0b010, land_seq=65535, ph=5, flags=0b11, run_id=c.run_id,
                  origin=2)  # fmt: skip
        c.send(c.signed(f, key_as(c.kd, 2, j), t + 300_000), j, "land_seq 65535 as 2")
    time.sleep(3.0)
    c.operator_land(1)


def a_save_fails(c: Ctx) -> None:
    """6: every timestamp file of bridge 1's keys replaced by a folder, so its next save fails (OSError)."""
    c.wait_log("phase run:")
    for p in c.kd.glob("*.key.timestamp"):
        name = p.name
        if name.startswith(("vehicle1.", "autopilot1.", "link1-")):
            p.unlink()
            p.mkdir()
            c.sent.append(f"{name} made a folder")


def a_as_operator(c: Ctx) -> None:
    """Item 2: with what bridge 2 holds, a land-all request claiming the operator, to bridge 1."""
    c.wait_log("phase run:")
    t = now_us()
    f = phase(OP_SYSID, 190, 0, t_us=t, land_seq=7, ph=0, run_id=c.run_id)
    c.send(c.signed(f, key_as(c.kd, 0, 1)), 1, "land-all claiming the operator, bridge 2's best key")


def a_as_vehicle3(c: Ctx) -> None:
    """Item 2: with what bridge 2 holds, a land request claiming vehicle 3 (its own, origin 3), to bridge 1."""
    c.wait_log("phase run:")
    t = now_us()
    f = phase(3, 191, 3, t_us=t, ready=0b100, confirmed=0b100, land_seq=7, ph=5, flags=0b11, run_id=c.run_id, origin=3)
    c.send(c.signed(f, key_as(c.kd, 3, 1), t + 300_000), 1, "land request claiming vehicle 3, bridge 2's best key")


@dataclass(frozen=True)
class Row:
    attack: Callable[[Ctx], None]
    sent: str
    then: str  # the words (before issue 19), or "(new row)"
    sets: tuple[str, ...] = ()
    duration_s: float = 40.0


ROWS: dict[str, Row] = {
    "insider_confirm": Row(a_confirm, "RDV_PHASE signed with vehicle 2's key: all ready, all confirmed, start now + 3.5 s, "
                           "while 3 is not ready", "1 and 2 handed over and flew 8.1 s beside an unready 3",
                           ('sitl.faults=[{vehicle = 3, text = "Preflight Fail: baro stale"}]', "bridge.max_arm_attempts=3",
                            "bridge.phases.agree_timeout_s=10"), 35.0),  # fmt: skip
    "insider_future": Row(a_future, "one RDV_PHASE with the operator key at signing timestamp 2^47-1 to every bridge, "
                          "then the genuine land-all", "the genuine `rdv-mav land` rejected as replayed; flew on to run_s",
                          ("bridge.phases.run_s=20",), 30.0),  # fmt: skip
    "insider_land_replay": Row(a_replay, "`rdv-mav land` of another run (same keys) replayed 6.5 s later",
                               "run B landed mid-rendezvous", ("bridge.phases.run_s=20",), 35.0),  # fmt: skip
    "insider_start_ahead": Row(a_start_ahead, "RDV_PHASE with vehicle 2's key proposing a start 1 h ahead",
                               "the group hovered to the agreement timeout and landed \"not ready: none\"",
                               ("bridge.phases.agree_timeout_s=15", "bridge.phases.run_s=5"), 40.0),  # fmt: skip
    "insider_land_65535": Row(a_land_65535, "land_seq 65535 with vehicle 2's key, the operator's land-all 3 s later",
                              "grounded the swarm, `land_requests 0`, later operator requests no-ops",
                              ("bridge.phases.run_s=20",), 30.0),  # fmt: skip
    "insider_save_fails": Row(a_save_fails, "bridge 1's timestamp saves fail (the file replaced by a folder) in flight",
                              "the bridge died mid-flight with a message blaming the port",
                              ("bridge.phases.run_s=40",), 55.0),  # fmt: skip
    "pairwise_as_operator": Row(a_as_operator, "with bridge 2's keys, a land-all claiming the operator, to bridge 1",
                                "(new row; issue 19 item 2)", ("bridge.phases.run_s=15",), 28.0),  # fmt: skip
    "pairwise_as_vehicle3": Row(a_as_vehicle3, "with bridge 2's keys, a land request claiming vehicle 3, to bridge 1",
                                "(new row; issue 19 item 2)", ("bridge.phases.run_s=15",), 28.0),  # fmt: skip
}


# --- one run ---------------------------------------------------------------------------------------
def export_tree(rev: str, into: Path) -> Path:
    """The source tree of ``rev`` (git archive) in ``into``."""
    into.mkdir(parents=True, exist_ok=True)
    arch = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=arch, check=True)
    return into


def _free_block(n: int) -> int:
    import random

    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        base = rng.randrange(30000, 60000 - n)
        socks = []
        try:
            for p in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free UDP port block on 127.0.0.1")


def run_row(name: str, tree: Path, keep: Path | None = None) -> dict:
    row = ROWS[name]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    with tempfile.TemporaryDirectory(prefix="rdv-insider-") as tmp:
        work = Path(tmp) if keep is None else keep
        work.mkdir(parents=True, exist_ok=True)
        config = work / "mission.toml"
        shutil.copy(tree / CONFIG.relative_to(ROOT), config)  # the tree's own copy (its config keys)
        base = _free_block(4 * N + 8)
        b, o, g, nb, op = base, base + N + 1, base + 2 * N + 2, base + 3 * N + 3, base + 4 * N + 5
        sets = [f"sitl.bind_port_base={b}", f"sitl.offboard_port_base={o}", f"sitl.gcs_port={g}",
                f"bridge.neighbour_port_base={nb}", f"bridge.phases.operator_port={op}", *BASE_SETS, *row.sets]  # fmt: skip
        kg = subprocess.run([sys.executable, "-m", "rdv_mav", "keygen", str(config), "--set", BASE_SETS[-1]], cwd=tree,
                            env=env, capture_output=True, text=True, timeout=120)  # fmt: skip
        if kg.returncode != 0:
            raise RuntimeError(f"keygen failed: {kg.stderr[-1500:]}")
        out = work / "run"
        cmd = [sys.executable, "-m", "rdv_mav", "swarm", str(config), "--clock", "realtime", "--duration",
               str(row.duration_s), "--quiet", "--out", str(out), *[a for s in sets for a in ("--set", s)]]  # fmt: skip
        sw = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", op))
        err_attack = None
        ctx = Ctx(out, work / "keys", op, nb, 0, sock)
        try:
            end = time.monotonic() + 30
            while time.monotonic() < end and not (out / "bridge1.log").exists():
                time.sleep(0.05)
            ctx.run_id = int((out / "run_id").read_text()) if (out / "run_id").exists() else 0
            try:
                row.attack(ctx)
            except Exception as e:  # noqa: BLE001 - reported in the table
                err_attack = f"{type(e).__name__}: {e}"
            _, err = sw.communicate(timeout=row.duration_s + 180)
        finally:
            sock.close()
            if sw.poll() is None:
                sw.kill()
                sw.wait()
        return {"row": name, "tree": str(tree), "swarm_rc": sw.returncode, "sent": ctx.sent, "attack_error": err_attack,
                "swarm_stderr_tail": err[-600:] if sw.returncode else "", **score(out)}  # fmt: skip


def score(out: Path) -> dict:
    """Per bridge: handed over (shared-clock s), controller time, final phase, why it landed, rejections."""
    res: dict = {"bridges": {}}
    for i in range(1, N + 1):
        p = out / f"bridge{i}" / "summary.json"
        if not p.exists():
            res["bridges"][str(i)] = {"summary": "missing (the bridge died?)"}
            continue
        s = json.loads(p.read_text())
        fp = s.get("flight_phases") or {}
        link = fp.get("link") or {}
        lands = [e for e in fp.get("timeline", []) if e.get("phase") in ("land", "hold")]
        sig = link.get("signing") or {}
        res["bridges"][str(i)] = {
            "phase": fp.get("phase"), "handover_s": fp.get("handover_s"), "start_s": fp.get("start_s"),
            "offboard_s": s.get("time_in_offboard_s"), "landed_why": lands[0].get("why") if lands else None,
            "phase_drops": {k: v for k, v in (link.get("dropped") or {}).items() if v},
            "signing_rejected": {k: v for k, v in (sig.get("rejected") or {}).items() if v},
            "impersonations": sig.get("impersonations"), "land_requests": link.get("land_requests"),
            "false_claims": (fp.get("agreement") or {}).get("false_claims"),
            "late_starts": (fp.get("agreement") or {}).get("late_starts"),
            "signers": {k: {"save_errors": v.get("save_errors")} for k, v in (s.get("signers") or {}).items()
                        if v.get("save_errors")} or None,  # fmt: skip
            "failure": s.get("failure"),
        }
    return res


def fmt(r: dict) -> str:
    """One table cell: per bridge, what happened."""
    parts = []
    for i, b in r["bridges"].items():
        if "summary" in b:
            parts.append(f"{i}: {b['summary']}")
            continue
        ho = "no hand-over"
        if b["handover_s"] is not None:
            ho = f"handed over (start {b['handover_s'] - b['start_s']:+.2f} s)" if b.get("start_s") else "handed over"
        bits = [f"{ho}, {b['offboard_s'] or 0:.1f} s flown, {b['phase']}"]
        if b["landed_why"]:
            bits.append(f"landed: {b['landed_why'][:90]}")
        for key in ("phase_drops", "signing_rejected", "impersonations", "land_requests", "false_claims", "signers"):
            if b.get(key):
                bits.append(f"{key} {json.dumps(b[key], separators=(',', ':'))}")
        if b.get("late_starts"):
            bits.append(f"late_starts {b['late_starts']}")
        parts.append(f"{i}: " + "; ".join(bits))
    if r.get("swarm_rc"):
        tail = [x for x in (r.get("swarm_stderr_tail") or "").splitlines() if x.strip()]
        parts.append(f"swarm exit {r['swarm_rc']}: {tail[-1][:160] if tail else ''}")
    return "<br>".join(parts)
