"""The bridge's pieces without sockets: frames and geodesy, PX4 mode encoding, parameters
(bytewise integers), stream schedules, the codec and signing keys, and the swarm methods the
bridge added (sliced stepping equals ``step``, per-drone phases, yaw setpoints), PX4's
takeoff altitude rule, and the batched telemetry frames against pymavlink's own packer."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from lpac_physics.mavlink import px4
from lpac_physics.mavlink.codec import Codec, SeenSignatures, encode_batch, load_signing_key
from lpac_physics.mavlink.coordinates import (
    Q_FLU_FRD,
    Q_NED_ENU,
    GeoOrigin,
    attitude_ned_frd,
    enu_to_ned,
    euler_zyx,
    quat_multiply,
    rotation_matrices,
    yaw_enu_to_ned,
)
from lpac_physics.mavlink.fleet import Vehicles
from lpac_physics.mavlink.px4_params import ParamStore, float_as_int, int_as_float
from lpac_physics.mavlink.settings import FlyConfig, ServeConfig
from lpac_physics.mavlink.telemetry import StreamSchedule, Telemetry
from lpac_physics.physics.swarm import Mode, MujocoSwarm

STARTS = np.array([[40.0, 40.0], [60.0, 40.0]])
WORLD = (200.0, 200.0)


def _quat(axis: tuple[float, float, float], angle_deg: float) -> np.ndarray:
    a = math.radians(angle_deg) / 2
    return np.array([[math.cos(a), *(math.sin(a) * np.array(axis))]])


@pytest.mark.parametrize(
    ("axis", "angle", "roll", "pitch", "yaw"),
    [
        ((0, 0, 1), 0.0, 0.0, 0.0, 90.0),  # facing east (ENU x) is NED yaw 90
        ((0, 0, 1), 90.0, 0.0, 0.0, 0.0),  # facing north
        ((0, 0, 1), 30.0, 0.0, 0.0, 60.0),
        ((0, 1, 0), 10.0, 0.0, -10.0, 90.0),  # nose down about FLU y (left) = negative pitch
        ((1, 0, 0), 10.0, 10.0, 0.0, 90.0),  # left side up about FLU x = right wing down, roll +
    ],
)
def test_attitudes_convert_to_ned_frd_euler_angles(axis, angle, roll, pitch, yaw):
    r, p, y = np.degrees(euler_zyx(attitude_ned_frd(_quat(axis, angle))))
    assert (r[0], p[0], y[0]) == pytest.approx((roll, pitch, yaw), abs=1e-9)


def test_attitude_conversion_is_the_quaternion_product():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    ref = quat_multiply(quat_multiply(Q_NED_ENU, q), Q_FLU_FRD)
    ref *= np.sign(ref[:, :1])
    assert attitude_ned_frd(q) == pytest.approx(ref, abs=1e-12)
    r = rotation_matrices(q)
    v = rng.normal(size=(20, 3))
    # R v = q v q*, checked through the quaternion product
    qv = quat_multiply(quat_multiply(q, np.column_stack([np.zeros(20), v])), q * [1, -1, -1, -1])
    assert np.einsum("nij,nj->ni", r, v) == pytest.approx(qv[:, 1:], abs=1e-12)


def test_enu_ned_and_yaw_maps_are_involutions():
    v = np.array([[1.0, 2.0, 3.0]])
    assert enu_to_ned(v).tolist() == [[2.0, 1.0, -3.0]]
    assert enu_to_ned(enu_to_ned(v)).tolist() == v.tolist()
    assert yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)
    assert yaw_enu_to_ned(yaw_enu_to_ned(0.3)) == pytest.approx(0.3)


def test_geodetic_round_trip_and_scale():
    home = GeoOrigin(*px4.DEFAULT_HOME)
    p = np.array([[0.0, 0.0, 0.0], [250.0, 0.0, 20.0], [0.0, 1000.0, -5.0], [-3e3, 4e3, 0.0]])
    lat, lon, alt = home.to_geodetic(p)
    assert lat[0] == home.lat_deg and lon[0] == home.lon_deg and alt[1] == 508.0
    # 1000 m north is 1000 / (R pi / 180) degrees of latitude
    assert lat[2] - home.lat_deg == pytest.approx(1000.0 / (6371000.0 * math.pi / 180), rel=1e-6)
    assert lon[1] > home.lon_deg and lat[1] == pytest.approx(home.lat_deg, abs=1e-6)
    assert home.to_enu(lat, lon, alt) == pytest.approx(p, abs=1e-6)


@pytest.mark.parametrize("bad", ["1,2", "a,b,c", "91,0,0", "0,181,0", "0,0,nan"])
def test_bad_home_is_one_clear_error(bad):
    with pytest.raises(ValueError, match=r"home|altitude"):
        GeoOrigin.parse(bad)


def test_custom_mode_encoding_is_px4s():
    assert px4.custom_mode(px4.MainMode.OFFBOARD) == 0x00060000
    hold = px4.custom_mode(px4.MainMode.AUTO, px4.AutoMode.LOITER)
    assert hold == 0x03040000
    assert px4.split_custom_mode(hold) == (4, 3)


def test_integer_parameters_travel_bytewise_and_bad_sets_echo_the_old_value():
    store = ParamStore(px4.px4_params(20.0, 5.0), np.array([1, 2]))
    assert store.column("MAV_SYS_ID").tolist() == [1, 2]
    i = store.find("COM_OBL_RC_ACT", -1)
    msg = store.message(1, i)
    assert msg.param_type == mavlink.MAV_PARAM_TYPE_INT32 and float_as_int(msg.param_value) == 0
    assert store.set(1, "COM_OBL_RC_ACT", int_as_float(4), mavlink.MAV_PARAM_TYPE_INT32) == i
    assert store.column("COM_OBL_RC_ACT").tolist() == [0, 4]
    store.set(1, "COM_OBL_RC_ACT", int_as_float(99), mavlink.MAV_PARAM_TYPE_INT32)  # not a choice
    store.set(1, "COM_OBL_RC_ACT", 4.0, mavlink.MAV_PARAM_TYPE_REAL32)  # wrong type
    store.set(1, "MIS_TAKEOFF_ALT", float("nan"), mavlink.MAV_PARAM_TYPE_REAL32)
    store.set(1, "MAV_SYS_ID", int_as_float(7), mavlink.MAV_PARAM_TYPE_INT32)  # read-only
    assert store.column("COM_OBL_RC_ACT").tolist() == [0, 4]
    assert store.column("MIS_TAKEOFF_ALT").tolist() == [20.0, 20.0]
    assert store.column("MAV_SYS_ID").tolist() == [1, 2]
    assert store.set(0, "NO_SUCH_PARAM", 1.0, mavlink.MAV_PARAM_TYPE_REAL32) is None


def test_stream_schedule_follows_rates_and_set_message_interval():
    s = StreamSchedule(2, px4.API_RATES_HZ)
    att = mavlink.MAVLINK_MSG_ID_ATTITUDE
    assert s.interval_us(0, att) == 10000
    assert s.set_interval(1, att, 100000) and s.interval_us(1, att) == 100000
    assert s.set_interval(1, att, -1) and s.interval_us(1, att) == -1
    assert s.set_interval(1, att, 0) and s.interval_us(1, att) == 10000
    assert not s.set_interval(1, 99999, 1000) and not s.set_interval(1, att, float("nan"))
    assert not s.set_interval(0, att, -5)
    sliced = StreamSchedule(1, px4.API_RATES_HZ, min_interval_s=0.008)
    assert sliced.set_interval(0, att, 2000) and sliced.interval_us(0, att) == 8000
    assert s.min_interval_s == 1.0 / px4.MAX_STREAM_HZ
    s.set_interval(1, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 500000)  # 2 Hz
    counts = np.zeros((2, len(s.ids)), dtype=int)
    for step in range(1, 1000):  # 10 s in 10 ms slices, the first at 0.01 s
        rows, ids = s.due(step * 0.01)
        for r, m in zip(rows, ids, strict=True):
            counts[r, np.searchsorted(s.ids, m)] += 1
    col = {int(m): i for i, m in enumerate(s.ids)}
    assert counts[0, col[att]] == 999 and counts[0, col[mavlink.MAVLINK_MSG_ID_HEARTBEAT]] == 10
    assert counts[1, col[mavlink.MAVLINK_MSG_ID_HEARTBEAT]] == 20
    assert counts[0, col[mavlink.MAVLINK_MSG_ID_HOME_POSITION]] == 5
    assert counts[0, col[mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION]] == 0  # on request only


def test_codec_counts_what_it_drops_and_signing_rejects_unsigned_and_foreign(tmp_path):
    rng = np.random.default_rng(5)
    key = rng.bytes(32)
    plain, signer = Codec(245, 190), Codec(245, 190, key)
    vehicle = Codec(1, 1, key)
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    frame = signer.encode(hb)
    assert [plain.encode(hb)[4] for _ in range(3)] == [0, 1, 2]  # sequence numbers count
    assert [m.get_type() for m in vehicle.decode(frame)] == ["HEARTBEAT"]
    assert vehicle.decode(frame) == []  # replayed: its timestamp is not newer
    assert vehicle.decode(plain.encode(hb)) == []
    assert vehicle.decode(Codec(245, 190, rng.bytes(32)).encode(hb)) == []
    bad_crc = bytearray(signer.encode(hb))
    bad_crc[-15] ^= 0xFF
    assert vehicle.decode(bytes(bad_crc)) == [] and vehicle.decode(rng.bytes(200)) == []
    rx = vehicle.rx
    assert (rx.messages, rx.unsigned, rx.bad_signature) == (1, 1, 2) and rx.malformed >= 2
    hexkey = tmp_path / "key"
    hexkey.write_text(key.hex() + "\n")
    assert load_signing_key(hexkey) == key
    hexkey.write_text("not a key")
    with pytest.raises(ValueError, match="token_hex"):
        load_signing_key(hexkey)
    with pytest.raises(ValueError, match="token_hex"):
        load_signing_key(tmp_path / "missing")


def test_a_signed_frame_is_accepted_by_one_vehicle_of_a_group_at_most():
    """A captured signed broadcast (ARM, target system 0) replayed to another vehicle under the
    shared key is refused there; fresh frames to each vehicle are accepted, in any order."""
    key = np.random.default_rng(6).bytes(32)
    seen = SeenSignatures()
    vehicles = [Codec(i, 1, key, seen=seen) for i in (1, 2)]
    alone = Codec(2, 1, key)  # no group: the replay would pass
    gcs = Codec(245, 190, key)
    arm = mavlink.MAVLink_command_long_message(0, 0, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    captured = gcs.encode(arm)
    assert [m.get_type() for m in vehicles[0].decode(captured)] == ["COMMAND_LONG"]
    assert vehicles[1].decode(captured) == [] and vehicles[1].rx.bad_signature == 1
    assert len(alone.decode(captured)) == 1
    first, second = gcs.encode(arm), gcs.encode(arm)
    assert len(vehicles[1].decode(second)) == 1 and len(vehicles[0].decode(first)) == 1
    small = SeenSignatures(capacity=2)
    assert [small.first_time(b) for b in (b"a", b"b", b"a", b"c", b"a")] == [
        True, True, False, True, True]  # "a" was forgotten when "c" came
    with pytest.raises(ValueError, match="capacity"):
        SeenSignatures(0)


def test_configs_reject_bad_values_with_the_fix():
    with pytest.raises(ValueError, match=r"0\.0\.0\.0"):
        ServeConfig(bind="localhost:1")
    with pytest.raises(ValueError, match="speed"):
        ServeConfig(speed=0.0)
    with pytest.raises(ValueError, match="port offset"):
        ServeConfig(port_offset=60000)
    with pytest.raises(ValueError, match="vehicles"):
        FlyConfig(vehicles=0)
    c = ServeConfig(port_offset=10, first_instance=2)
    assert c.api_ports(1) == (14593, 14553) and c.gcs_ports(1) == (18583, 14560)


def test_every_instance_has_ports_of_its_own_and_px4s_for_the_first_ten():
    """No instance's port is another's, the GCS's or 14550 (issue: from 40 vehicles on, PX4's
    layout sends each vehicle's API link to another vehicle's bound port)."""
    ports = [px4.ports_of_instance(j) for j in range(px4.MAX_INSTANCE + 1)]
    for j in range(10):  # PX4 SITL's layout
        assert ports[j] == px4.InstancePorts(14580 + j, 14540 + j, 18570 + j, 14550)
    owned = [q for p in ports for q in (p.api_local, p.api_remote, p.gcs_local)]
    assert len(set(owned)) == len(owned) and 14550 not in owned
    assert {p.gcs_remote for p in ports} == {14550}  # QGroundControl's, told apart by system id
    assert ports[10].api_remote == 14610 and ports[254].api_local == 15154
    serve, fly = ServeConfig(port_offset=7, first_instance=30), FlyConfig(vehicles=255)
    assert serve.api_ports(2) == (14900 + 32 + 7, 14600 + 32 + 7)
    assert [fly.port(i) for i in range(255)] == [p.api_remote for p in ports]
    assert px4.port_ranges([14541, 14540, 14610, 14612, 14611]) == "14540-14541, 14610-14612"
    with pytest.raises(ValueError, match="instance 255: need 0-254"):
        px4.ports_of_instance(255)


def test_sliced_step_is_step():
    a = MujocoSwarm(STARTS, WORLD, 0.2, 5.0)
    b = MujocoSwarm(STARTS, WORLD, 0.2, 5.0)
    a.takeoff()
    b.takeoff()
    u = np.array([[3.0, 1.0], [-2.0, 0.5]])
    for _ in range(3):
        a.step(u)
        for _ in b.step_slices(u, 25):
            pass
    assert np.array_equal(a.positions_3d_m, b.positions_3d_m)
    assert a.steps == b.steps and a.time_s == b.time_s and a.ticks == b.ticks
    with pytest.raises(ValueError, match="divide"):
        next(iter(b.step_slices(u, 7)))


def test_per_drone_phases_and_yaw():
    swarm = MujocoSwarm(STARTS, WORLD, 0.2, 5.0)
    swarm.set_phases(np.array([0, 1]), Mode.LANDED)  # on the ground: motors off
    for _ in range(10):
        swarm.step(np.zeros((2, 2)))
    assert swarm.positions_3d_m[:, 2].max() < 0.5 and (swarm.modes == Mode.LANDED).all()
    swarm.set_phases(np.array([1]), Mode.TAKEOFF)
    with pytest.raises(ValueError, match="cannot go from LANDED to LANDING"):
        swarm.set_phases(np.array([0]), Mode.LANDING)
    with pytest.raises(ValueError, match="TAKEOFF, LANDING or LANDED"):
        swarm.set_phases(np.array([0]), Mode.COVER)
    swarm.set_yaw_setpoints(np.array([0.0, 1.0]))
    for _ in range(60):
        swarm.step(np.zeros((2, 2)))
    assert swarm.modes.tolist() == [Mode.LANDED, Mode.COVER]
    _, _, yaw = euler_zyx(attitude_ned_frd(swarm.quaternions_wxyz))
    assert float(yaw_enu_to_ned(yaw[1])) == pytest.approx(1.0, abs=0.05)
    assert swarm.positions_3d_m[0, 2] < 0.5 and swarm.positions_3d_m[1, 2] > 15.0
    with pytest.raises(ValueError, match="finite"):
        swarm.set_yaw_setpoints(np.array([0.0, np.nan]))


def _vehicles() -> Vehicles:
    swarm = MujocoSwarm(STARTS, WORLD, 0.2, 5.0)
    params = ParamStore(px4.px4_params(20.0, 5.0), np.array([1, 2]))
    vehicles = Vehicles(swarm, np.array([1, 2]), params, 0.2, origin_alt_m=488.0)
    params.set(0, "MIS_TAKEOFF_ALT", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
    return vehicles


@pytest.mark.parametrize(
    ("param7", "altitude", "notice"),
    [
        (math.nan, 2.5, "Using minimum takeoff altitude: 2.50 m"),  # NaN: MIS_TAKEOFF_ALT
        (488.0 + 7.0, 7.0, None),  # param7 is AMSL; home is 488 m
        (488.0 + 2.45, 2.5, None),  # raised to MIS_TAKEOFF_ALT, within 10 cm: quietly
        (488.0 + 1.0, 2.5, "Using minimum takeoff altitude: 2.50 m"),
        (488.0 + 500.0, 120.0, None),  # the swarm's ceiling
    ],
)
def test_takeoff_altitude_is_px4s(param7, altitude, notice):
    vehicles = _vehicles()
    estimate = np.column_stack([STARTS, np.zeros(2)])
    vehicles.state.armed[0] = True
    p = (-1, 0, 0, math.nan, math.nan, math.nan, param7)
    result = vehicles.command(0, mavlink.MAV_CMD_NAV_TAKEOFF, p, 0.0, estimate)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    assert vehicles.swarm.modes.tolist() == [Mode.TAKEOFF, Mode.LANDED]
    assert vehicles.swarm.altitude_setpoints_m[0] == pytest.approx(altitude)
    assert [n.text for n in vehicles.notices] == ([notice] if notice else [])


def test_takeoff_in_the_air_never_descends():
    vehicles = _vehicles()
    estimate = np.column_stack([STARTS, [30.0, 0.0]])  # vehicle 0 reported at 30 m
    vehicles.state.armed[0] = True
    vehicles.command(0, mavlink.MAV_CMD_NAV_TAKEOFF, (0,) * 6 + (488.0 + 10.0,), 0.0, estimate)
    assert vehicles.swarm.altitude_setpoints_m[0] == pytest.approx(30.0)
    assert vehicles.notices[-1].text == "Already higher than takeoff altitude"


def _codecs(seqs: list[int]) -> list[Codec]:
    codecs = [Codec(i + 1, 1) for i in range(len(seqs))]
    for c, seq in zip(codecs, seqs, strict=True):
        c.mav.seq = seq
    return codecs


def test_batched_telemetry_frames_are_pymavlinks_byte_for_byte():
    """Every stream and requested message, built for all vehicles at once and framed by
    ``encode_batch``, equals the same vehicle's pymavlink message packed by pymavlink, in
    states that reach every branch (armed or not, modes, negative angles and altitudes)."""
    rng = np.random.default_rng(3)
    vehicles = _vehicles()
    telemetry = Telemetry(vehicles, GeoOrigin(47.397742, 8.545594, 488.0))
    st, n = vehicles.state, 2
    ks = np.arange(n)
    checked = 0
    for trial in range(20):
        st.armed[:] = rng.random(n) < 0.5
        st.main_mode[:] = rng.integers(1, 8, n)
        st.sub_mode[:] = rng.integers(0, 8, n)
        st.applied_raw[:] = rng.normal(0, 50, st.applied_raw.shape)
        st.applied_mask[:] = rng.integers(0, 4096, n)
        st.yaw_sp[:] = rng.uniform(-4, 4, n)
        st.yaw_rate[:] = rng.normal(0, 1, n)
        snap = telemetry.snapshot(0.1 * (trial + 1))
        for name in ("roll", "pitch", "yaw", "alt_m", "lat_deg", "lon_deg"):
            getattr(snap, name)[:] += rng.normal(0, 3, n)
        snap.velocity_ned[:] = rng.normal(0, 5, (n, 3))
        for msg_id in telemetry.builders:
            seqs = rng.integers(0, 256, n).tolist()
            fast = telemetry.frames(msg_id, snap, ks, batch := _codecs(seqs))
            plain = [c.encode(telemetry.message(msg_id, snap, k))
                     for c, k in zip(_codecs(seqs), range(n), strict=True)]  # fmt: skip
            assert fast == plain, mavlink.mavlink_map[msg_id].msgname
            assert [c.mav.seq for c in batch] == [(q + 1) % 256 for q in seqs]
            checked += 1
    assert checked == 20 * len(telemetry.builders)
    parsed = Codec(200, 1).decode(b"".join(fast))
    assert [m.get_srcSystem() for m in parsed] == [1, 2]


def test_batched_frames_trim_trailing_zeros_and_refuse_signed_links(tmp_path):
    zero = encode_batch(_codecs([7]), mavlink.MAVLink_timesync_message, (0, 0))
    assert zero == [_codecs([7])[0].encode(mavlink.MAVLink_timesync_message(0, 0))]
    assert zero[0][1] == 1  # an all-zero payload keeps one byte
    arrays = (np.array([1, 2]), 0, 0, 0, 0, np.array([[1, 2, 3, 4, 5, 6, 7, 8], [0] * 8]))
    frames = encode_batch(_codecs([0, 0]), mavlink.MAVLink_autopilot_version_message,
                          (*arrays, (0,) * 8, (0,) * 8, 0, 0, 9, (0,) * 18))  # fmt: skip
    assert frames[0] == _codecs([0])[0].encode(mavlink.MAVLink_autopilot_version_message(
        1, 0, 0, 0, 0, [1, 2, 3, 4, 5, 6, 7, 8], [0] * 8, [0] * 8, 0, 0, 9, [0] * 18))
    assert encode_batch([], mavlink.MAVLink_timesync_message, (0, 0)) == []
    signed = Codec(1, 1, key=bytes(range(32)))
    with pytest.raises(ValueError, match="signed"):
        encode_batch([signed], mavlink.MAVLink_timesync_message, (0, 0))


@pytest.mark.parametrize(
    ("message_class", "row", "error"),
    [
        (mavlink.MAVLink_vfr_hud_message, (1.0, 1.0, 90, -1, 20.0, 0.0), struct.error),
        (mavlink.MAVLink_vfr_hud_message, (1.0, 1.0, 90, 70_000, 20.0, 0.0), struct.error),
        (mavlink.MAVLink_vfr_hud_message, (1e39, 1.0, 90, 50, 20.0, 0.0), OverflowError),
        (mavlink.MAVLink_vfr_hud_message, (1.0, 1.0, 90.5, 50, 20.0, 0.0), struct.error),
    ],
)
def test_batched_frames_refuse_what_pymavlink_refuses(message_class, row, error):
    """NumPy would wrap -1 into an unsigned field and overflow a float silently; the batch
    raises as pymavlink's packer does."""
    with pytest.raises(error):
        _codecs([0])[0].encode(message_class(*row))
    columns = tuple(np.array([v, v]) for v in row)
    with pytest.raises(error):
        encode_batch(_codecs([0, 0]), message_class, columns)
    fine = tuple(np.array([v, v]) for v in (1.0, 1.0, 90, 50, 20.0, 0.0))
    assert len(encode_batch(_codecs([0, 0]), message_class, fine)) == 2
