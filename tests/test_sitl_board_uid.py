"""The simulator's board id (``--board-uid``), the airframe of a vehicle over its flights
(``--airframe-seed``) and the tlog's clock (``--tlog-epoch``): a simulated vehicle announces its flight
controller's unique id as ArduPilot does, so the fleet tells simulated vehicles apart by it.

ArduPilot's behaviour copied (``AP_HAL_ChibiOS/Util.cpp`` ``get_system_id`` / ``_unformatted``,
``GCS_Common.cpp`` ``send_banner``, ``send_autopilot_version``, ``handle_param_request_list``,
``handle_command_request_autopilot_capabilities``): the banner line "<board> XXXXXXXX XXXXXXXX XXXXXXXX"
(each group a little-endian word of the MCU id), AUTOPILOT_VERSION with the raw id in ``uid2`` and
``uid`` 0. Without the options the tlog is byte for byte what it was (the digests of
``test_sitl_airframe.py``; here: the options at their defaults give the same bytes).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav2
from tlogs import read_tlog

from sitl_stub import BoardId, Simulator, __version__, make_mission, parse_board_uid
from sitl_stub.__main__ import main
from sitl_stub.mavlink_out import TLOG_EPOCH_US, MavlinkEmitter, flight_sw_version

HEX = "001A002F3039511333333539"
LINE = "sitl_stub 001A002F 30395113 33333539"
RAW = bytes([0x2F, 0x00, 0x1A, 0x00, 0x13, 0x51, 0x39, 0x30, 0x39, 0x35, 0x33, 0x33])
SPEC = "mass=1.2,inertia=1.3,arm=0.9,thrust=1.1,lag=0.035,delay=0.02,cg=8,spread=0.04"


def _fly(path: Path, *argv: str, duration: str = "3") -> Path:
    assert main(["--fast", "-q", "--tlog", str(path), "--mission", "hover", "--duration", duration,
                 "--seed", "4", *argv]) == 0
    return path


# --- the id -----------------------------------------------------------------------------------------------
def test_board_id_prints_and_packs_as_chibios() -> None:
    b = parse_board_uid(HEX.lower())
    assert b == BoardId(HEX) and b.hex == HEX
    assert b.text == LINE and b.groups == ("001A002F", "30395113", "33333539")
    assert b.raw == RAW  # serialid[0..11]: the printed groups are its words, most significant byte first
    assert b.uid2 == tuple(RAW) + (0,) * 6
    assert parse_board_uid("001A002F 30395113 33333539", "CubeOrange").text == "CubeOrange " + LINE[10:]


@pytest.mark.parametrize(("text", "name", "message"), [
    ("001A002F", "sitl_stub", "expected 24 hex digits"),
    ("001A002F303951133333353G", "sitl_stub", "expected 24 hex digits"),
    (HEX, "two words", "board name: expected 1 to 23 printable ASCII"),
    (HEX, "x" * 24, "board name: expected 1 to 23"),
])
def test_bad_board_ids(text: str, name: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_board_uid(text, name)


def test_cli_errors_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = str(tmp_path / "x.tlog")
    cases = [
        (["--board-uid", "12AB"], "--board-uid: board uid: expected 24 hex digits"),
        (["--board-name", "CubeOrange"], "--board-name: give it with --board-uid"),
        (["--board-uid", HEX, "--board-name", "a b"], "--board-uid: board name"),
        (["--airframe-seed", "3"], "--airframe-seed: expected an int >= 0 given with --airframe"),
        (["--airframe", SPEC, "--airframe-seed", "-1"], "--airframe-seed: expected an int >= 0"),
        (["--tlog-epoch", "-5"], "--tlog-epoch: expected a Unix time in s"),
        (["--tlog-epoch", "nan"], "--tlog-epoch: expected a Unix time in s"),
    ]
    for extra, message in cases:
        assert main(["--fast", "-q", "--tlog", out, "--duration", "1", *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (extra, err)
    assert main(["--fast", "-q", "--out", "udpout:127.0.0.1:14550", "--duration", "1",
                 "--tlog-epoch", "1"]) == 2
    assert "--tlog-epoch: give it with --tlog" in capsys.readouterr().err


# --- what the vehicle sends -------------------------------------------------------------------------------
def test_tlog_announces_the_board_at_boot(tmp_path: Path) -> None:
    msgs = read_tlog(_fly(tmp_path / "b.tlog", "--anonymous", "--board-uid", HEX))
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    versions = [m for m in msgs if m.get_type() == "AUTOPILOT_VERSION"]
    assert [(t.text, t.severity) for t in texts] == [(LINE, mav2.MAV_SEVERITY_INFO)]
    (av,) = versions
    assert bytes(av.uid2) == RAW + bytes(6) and av.uid == 0  # as ArduPilot: the id in uid2
    assert av.flight_sw_version == flight_sw_version(__version__) == 0x00010000  # 0.1.0, DEV
    assert av.capabilities == mav2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mav2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    names = [m.get_type() for m in msgs]
    # at boot (step 0), after the step's streams and before the parameters
    assert names.index("STATUSTEXT") < names.index("AUTOPILOT_VERSION") < names.index("PARAM_VALUE")
    assert all(m._timestamp == TLOG_EPOCH_US / 1e6 for m in texts + versions)
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 1 for m in texts + versions)


class _Link:
    def __init__(self) -> None:
        self.inbox: list[mav2.MAVLink_message] = []

    def write(self, buf: bytes) -> None:
        pass

    def recv_msg(self) -> mav2.MAVLink_message | None:
        return self.inbox.pop(0) if self.inbox else None

    def close(self) -> None:
        pass


def _from_gcs(msg: mav2.MAVLink_message) -> mav2.MAVLink_message:
    buf = msg.pack(mav2.MAVLink(None, srcSystem=255, srcComponent=190))
    return mav2.MAVLink(None).parse_char(buf)


def _command(command: int, p1: float = 0.0) -> mav2.MAVLink_message:
    return _from_gcs(mav2.MAVLink_command_long_message(1, 1, command, 0, p1, 0, 0, 0, 0, 0, 0))


def _emitter(board: BoardId | None) -> tuple[MavlinkEmitter, _Link]:
    link = _Link()
    em = MavlinkEmitter(Simulator(mission=make_mission("hover", 20), seed=0), [link], board=board)
    em.tick()  # boot: streams, (banner, AUTOPILOT_VERSION,) parameters
    return em, link


def _answers(em: MavlinkEmitter, link: _Link, msg: mav2.MAVLink_message) -> list[tuple]:
    link.inbox.append(msg)
    parser = mav2.MAVLink(None)
    out = []
    for p in em.tick():
        m = parser.parse_char(p)
        if m.get_type() == "COMMAND_ACK":
            out.append(("ACK", m.command, m.result))
        elif m.get_type() == "AUTOPILOT_VERSION":
            out.append(("AUTOPILOT_VERSION", bytes(m.uid2[:12])))
        elif m.get_type() == "STATUSTEXT":
            out.append(("STATUSTEXT", m.text))
        elif m.get_type() == "PARAM_VALUE":
            out.append(("PARAM_VALUE",))
    return out


def test_the_board_answers_what_a_ground_station_asks() -> None:
    em, link = _emitter(parse_board_uid(HEX))
    av = ("AUTOPILOT_VERSION", RAW)
    req, caps, banner = (mav2.MAV_CMD_REQUEST_MESSAGE, mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                         mav2.MAV_CMD_DO_SEND_BANNER)
    assert _answers(em, link, _command(req, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)) == [
        ("ACK", req, mav2.MAV_RESULT_ACCEPTED), av]
    assert _answers(em, link, _command(req, mav2.MAVLINK_MSG_ID_GPS_RAW_INT)) == [
        ("ACK", req, mav2.MAV_RESULT_UNSUPPORTED)]  # the simulator sends no other message on request
    assert _answers(em, link, _command(caps, 1)) == [("ACK", caps, mav2.MAV_RESULT_ACCEPTED), av]
    assert _answers(em, link, _command(caps, 0)) == [("ACK", caps, mav2.MAV_RESULT_FAILED)]  # as ArduPilot
    assert _answers(em, link, _command(banner)) == [("ACK", banner, mav2.MAV_RESULT_ACCEPTED),
                                                    ("STATUSTEXT", LINE)]
    assert _answers(em, link, _from_gcs(mav2.MAVLink_autopilot_version_request_message(1, 1))) == [av]
    assert _answers(em, link, _from_gcs(mav2.MAVLink_autopilot_version_request_message(2, 1))) == []
    listed = _answers(em, link, _from_gcs(mav2.MAVLink_param_request_list_message(1, 1)))
    assert listed == [("STATUSTEXT", LINE)] + [("PARAM_VALUE",)] * len(em.params)  # banner first


def test_without_a_board_nothing_is_announced_or_answered() -> None:
    em, link = _emitter(None)
    for cmd in (mav2.MAV_CMD_REQUEST_MESSAGE, mav2.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                mav2.MAV_CMD_DO_SEND_BANNER):
        assert _answers(em, link, _command(cmd, 148 if cmd == mav2.MAV_CMD_REQUEST_MESSAGE else 1)) == [
            ("ACK", cmd, mav2.MAV_RESULT_UNSUPPORTED)]
    assert _answers(em, link, _from_gcs(mav2.MAVLink_autopilot_version_request_message(1, 1))) == []
    assert _answers(em, link, _from_gcs(mav2.MAVLink_param_request_list_message(1, 1))) == [
        ("PARAM_VALUE",)] * len(em.params)


# --- defaults unchanged; the tlog clock; the airframe seed -------------------------------------------------
def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_options_at_their_defaults_change_no_byte(tmp_path: Path) -> None:
    plain = _sha(_fly(tmp_path / "a.tlog", "--airframe", SPEC))
    assert _sha(_fly(tmp_path / "b.tlog", "--airframe", SPEC, "--airframe-seed", "4",
                     "--tlog-epoch", str(TLOG_EPOCH_US // 1_000_000))) == plain


def test_tlog_epoch_moves_the_stamps_only(tmp_path: Path) -> None:
    a = read_tlog(_fly(tmp_path / "a.tlog"))
    b = read_tlog(_fly(tmp_path / "b.tlog", "--tlog-epoch", "1700086400.5"))
    assert [m.get_msgbuf() for m in a] == [m.get_msgbuf() for m in b]
    assert b[0]._timestamp == pytest.approx(1700086400.5) and a[0]._timestamp == 1_700_000_000
    assert {round(mb._timestamp - ma._timestamp, 6) for ma, mb in zip(a, b, strict=True)} == {86400.5}


def test_airframe_seed_keeps_one_vehicle_over_flights(tmp_path: Path) -> None:
    def hover_param(path: Path) -> float:
        return next(m.param_value for m in read_tlog(path)
                    if m.get_type() == "PARAM_VALUE" and m.param_id == "MOT_THST_HOVER")

    one = [hover_param(_fly(tmp_path / f"s{s}.tlog", "--airframe", SPEC, "--airframe-seed", "77", "--seed",
                            str(s))) for s in (1, 2)]
    other = [hover_param(_fly(tmp_path / f"o{s}.tlog", "--airframe", SPEC, "--seed", str(s))) for s in (1, 2)]
    assert one[0] == one[1]  # the same spread factors and CG: the same true hover thrust
    assert other[0] != other[1]  # drawn from each flight's seed


# --- the fleet tells the vehicle by it ---------------------------------------------------------------------
@pytest.mark.slow
def test_fleet_replay_keys_the_vehicle_by_its_board_id(tmp_path: Path) -> None:
    from mavhealth.fleet.vehicles import vehicle_key
    from mavhealth.fleet.work import ReplaySettings, replay_log

    keys = []
    for i, uid in enumerate((HEX, "0033001F3138511536393632")):
        path = _fly(tmp_path / f"v{i}.tlog", "--anonymous", "--board-uid", uid, "--airframe", SPEC,
                    duration="20")
        outcome = replay_log(str(path), ReplaySettings())
        assert outcome.ok, outcome.reason
        groups = " ".join((uid[0:8], uid[8:16], uid[16:24]))
        assert groups in outcome.meta["board_id"]
        key = vehicle_key(outcome.identity, outcome.path, outcome.meta.get("board_id", ""))
        assert key.vehicle_from == "uid" and key.vehicle_id.startswith("uid:") and groups in key.vehicle_id
        assert key.uid and groups in key.uid
        keys.append(key.vehicle_id)
    assert keys[0] != keys[1]  # two boards, two vehicles (both sysid 1, the same frame)
