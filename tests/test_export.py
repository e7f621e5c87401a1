"""Export of a session to MCAP / rosbag2 / CSV, read back with rosbags, the mcap library and import_csv."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bayes_proprio.design import load_preset
from bayes_proprio.errors import InputError
from bayes_proprio.export import ExportOptions, export_session
from bayes_proprio.export.shape import ShapeSampler
from bayes_proprio.mechanics.chain import ChainModel, Contact
from bayes_proprio.samples import Stream
from bayes_proprio.session import RosTopics, SessionWriter, import_csv, import_rosbag, read_session, write_estimates

N_EST = 40
T_OFF = 0.25  # the session starts at 0.25 s


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> tuple[Path, dict]:
    """A two-cable session on the NCR preset: 1 kHz wrench, 200 Hz tension/displacement, and an
    estimate set in contact from the 10th estimate on, with a known state and covariance."""
    d = load_preset("ncr_3p5mm")
    path = tmp_path_factory.mktemp("exp") / "s.h5"
    rng = np.random.default_rng(3)
    tw = T_OFF + np.arange(200) / 1000.0
    wrench = rng.normal(size=(200, 6)) * [0.01, 0.01, 0.02, 0.3, 0.3, 0.1] + [0, 0, 1.0, 0, 0, 0]
    tt = T_OFF + np.arange(40) / 200.0
    tension = np.column_stack([np.linspace(2.0, 3.0, 40), np.full(40, 0.3)])
    disp = np.column_stack([np.linspace(0.1, 0.4, 40), np.full(40, -0.05)])
    with SessionWriter(path, 2, d.toml_text, d.name, overwrite=True) as w:
        w.append_block(Stream.WRENCH, tw, wrench)
        w.append_block(Stream.TENSION, tt, tension)
        w.append_block(Stream.DISPLACEMENT, tt, disp)
    te = tt[:N_EST]
    mean = np.zeros((N_EST, 6))
    mean[:, 0] = -0.05  # Fx [N]
    mean[:, 3] = 12.0  # s_c [mm]
    mean[:, 4:] = 1.0
    cov = np.tile(np.diag([1e-6, 1e-6, 1e-6, 0.25, 1e-6, 1e-6]), (N_EST, 1, 1))
    inc = np.arange(N_EST) >= 10
    tip = np.column_stack([np.linspace(1, 2, N_EST), np.zeros(N_EST), np.full(N_EST, 30.0)])
    tip_cov = np.tile(np.diag([0.04, 0.0, 0.01]), (N_EST, 1, 1))
    mism = np.arange(N_EST) % 7 == 0
    labels = ["Fx [N]", "Fy [N]", "Fz [N]", "s_c [mm]", "eta_0 [1]", "eta_1 [1]"]
    write_estimates(
        path,
        "ukf",
        te,
        mean,
        cov,
        labels,
        extra={
            "in_contact": inc,
            "tip_pos": tip,
            "tip_cov": tip_cov,
            "nis": np.full(N_EST, 3.0),
            "nis_dof": np.full(N_EST, 5, np.int32),
            "nis_mismatch": mism,
        },
        meta={"side": -1.0},
    )
    return path, dict(
        design=d,
        tw=tw,
        wrench=wrench,
        tt=tt,
        tension=tension,
        disp=disp,
        te=te,
        mean=mean,
        cov=cov,
        inc=inc,
        tip=tip,
        tip_cov=tip_cov,
        mism=mism,
    )


def _read_all(bag: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        for c, ts, raw in r.messages():
            out.setdefault(c.topic, []).append((ts, r.deserialize(raw, c.msgtype)))
    return types, out


def _stamp(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


@pytest.mark.parametrize("to,ext", [("mcap", ".mcap"), ("rosbag2", ".db3")])
def test_bag_reads_back_with_values_stamps_and_frames(session, tmp_path, to, ext):
    path, k = session
    bag = tmp_path / "bag"
    res = export_session(path, to, bag, ExportOptions(shape_rate_hz=np.inf))
    assert (bag / "metadata.yaml").is_file() and len(list(bag.glob("*" + ext))) == 1
    from rosbags.rosbag2 import Reader

    with Reader(bag) as rd:  # /tf_static latched as ROS 2 publishes it
        (tf,) = [c for c in rd.connections if c.topic == "/tf_static"]
        assert tf.ext.offered_qos_profiles[0].durability.name == "TRANSIENT_LOCAL"
    assert res.time_offset_s == 0.0 and res.shapes_failed == 0
    types, msgs = _read_all(bag)
    assert types["/ft_sensor/wrench"] == "geometry_msgs/msg/WrenchStamped"
    assert types["/bayes_proprio/ukf/contact_point"] == "geometry_msgs/msg/PointStamped"
    assert types["/bayes_proprio/ukf/contact_point_covariance"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
    assert types["/bayes_proprio/ukf/backbone"] == "nav_msgs/msg/Path"
    # sensor stream: every row, stamps = session time in ns, torque N*mm -> N*m, sensor frame
    w = msgs["/ft_sensor/wrench"]
    assert len(w) == 200
    ts = np.array([t for t, _ in w])
    np.testing.assert_array_equal(ts, np.round(k["tw"] * 1e9).astype(np.int64))
    assert all(_stamp(m) == t for t, m in w) and {m.header.frame_id for _, m in w} == {"ft_sensor"}
    got = np.array(
        [
            [
                m.wrench.force.x,
                m.wrench.force.y,
                m.wrench.force.z,
                m.wrench.torque.x,
                m.wrench.torque.y,
                m.wrench.torque.z,
            ]
            for _, m in w
        ]
    )
    np.testing.assert_allclose(got, k["wrench"] / [1, 1, 1, 1000, 1000, 1000], rtol=0, atol=1e-15)
    tens = np.array([m.effort for _, m in msgs["/cables/tension"]])
    np.testing.assert_allclose(tens, k["tension"], atol=0)
    disp = np.array([m.position for _, m in msgs["/cables/displacement"]])
    np.testing.assert_allclose(disp, k["disp"] / 1000.0, atol=1e-15)
    (tf,) = [m for _, m in msgs["/tf_static"]]
    tr = tf.transforms[0]
    assert (tr.header.frame_id, tr.child_frame_id) == ("ft_sensor", "base")
    np.testing.assert_allclose(
        [tr.transform.translation.x, tr.transform.translation.y, tr.transform.translation.z],
        k["design"].ft_sensor.offset / 1000.0,
    )
    from bayes_proprio.export.messages import rotation_to_quaternion

    q = tr.transform.rotation
    np.testing.assert_allclose([q.w, q.x, q.y, q.z], rotation_to_quaternion(k["design"].ft_sensor.rotation))
    # estimates: force in the base frame, every estimate
    f = msgs["/bayes_proprio/ukf/contact_force"]
    assert len(f) == N_EST and {m.header.frame_id for _, m in f} == {"base"}
    np.testing.assert_allclose([m.wrench.force.x for _, m in f], k["mean"][:, 0])
    state = np.array([m.data for _, m in msgs["/bayes_proprio/ukf/state"]])
    np.testing.assert_allclose(state, k["mean"])
    assert msgs["/bayes_proprio/ukf/state"][0][1].layout.dim[0].label.split(",")[3] == "s_c [mm]"
    health = np.array([m.data for _, m in msgs["/bayes_proprio/ukf/health"]])
    np.testing.assert_array_equal(health[:, 0].astype(bool), k["inc"])
    np.testing.assert_array_equal(health[:, 3].astype(bool), k["mism"])
    tc = msgs["/bayes_proprio/ukf/tip_covariance"]
    C = np.array(tc[5][1].pose.covariance).reshape(6, 6)
    np.testing.assert_allclose(C[:3, :3], k["tip_cov"][5] / 1e6)
    # the contact point only in contact, on the chain's solution at the mean; the backbone at every estimate
    cp = msgs["/bayes_proprio/ukf/contact_point"]
    assert len(cp) == int(k["inc"].sum())
    assert [t for t, _ in cp] == list(np.round(k["te"][k["inc"]] * 1e9).astype(np.int64))
    assert len(msgs["/bayes_proprio/ukf/backbone"]) == N_EST
    i = 20
    model = ChainModel(k["design"], tol=1e-7)
    sol = model.solve_force(k["tension"][i], Contact(k["mean"][i, :3], 12.0, side=-1.0), eta=[1.0, 1.0])
    p_mean = np.array([[m.point.x, m.point.y, m.point.z] for _, m in cp])[i - 10] * 1000.0
    # the point at the mean state: the chain's contact point (on the body's surface) for that state
    np.testing.assert_allclose(p_mean, sol.contact_points[0], atol=1e-4)
    path_msg = msgs["/bayes_proprio/ukf/backbone"][i][1]
    tipm = np.array([[p.pose.position.x, p.pose.position.z] for p in path_msg.poses[-1:]])[0] * 1000.0
    np.testing.assert_allclose(tipm, sol.tip_position()[[0, 2]], atol=1e-4)
    assert {path_msg.header.frame_id} == {"base"}
    # the covariance: only s_c uncertain (sigma 0.5 mm) moves the point along the unit tangent
    cpc = np.array(msgs["/bayes_proprio/ukf/contact_point_covariance"][i - 10][1].pose.covariance).reshape(6, 6)
    Cp = cpc[:3, :3] * 1e6
    assert np.trace(Cp) == pytest.approx(0.25, rel=0.05)
    assert np.all(np.linalg.eigvalsh(Cp) > -1e-12)


def test_mcap_file_is_valid_mcap_with_ros2_schemas(session, tmp_path):
    from mcap.reader import make_reader

    path, _ = session
    bag = tmp_path / "bag"
    export_session(path, "mcap", bag, ExportOptions(shape_rate_hz=10.0))
    (f,) = bag.glob("*.mcap")
    with open(f, "rb") as fh:
        r = make_reader(fh)
        summary = r.get_summary()
        schemas = {s.name: s.encoding for s in summary.schemas.values()}
        chans = {c.topic: c.message_encoding for c in summary.channels.values()}
        n = sum(summary.statistics.channel_message_counts.values())
    assert schemas["geometry_msgs/msg/WrenchStamped"] == "ros2msg" and schemas["nav_msgs/msg/Path"] == "ros2msg"
    assert set(chans.values()) == {"cdr"}
    assert "/bayes_proprio/ukf/contact_point" in chans and "/tf_static" in chans
    with open(f, "rb") as fh:
        times = [m.log_time for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]
    assert len(times) == n and times == sorted(times)  # written in time order


def test_every_message_decodes_from_the_schemas_the_file_carries(session, tmp_path):
    """What Foxglove does on opening the file: parse each channel's embedded ``ros2msg`` schema
    text (with its ``MSG:`` dependencies) and decode the CDR payload with it, without rosbags'
    type store. A schema that lacks a dependency or disagrees with the payload fails here."""
    mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")
    from mcap.reader import make_reader

    path, _ = session
    bag = tmp_path / "bag"
    export_session(path, "mcap", bag, ExportOptions(shape_rate_hz=10.0))
    (f,) = bag.glob("*.mcap")
    with open(f, "rb") as fh:
        decoded = list(make_reader(fh, decoder_factories=[mcap_ros2_decoder.DecoderFactory()]).iter_decoded_messages())
    by_topic: dict[str, list] = {}
    for _, channel, _, msg in decoded:
        by_topic.setdefault(channel.topic, []).append(msg)
    with open(f, "rb") as fh:
        counts = make_reader(fh).get_summary().statistics.channel_message_counts
    assert len(decoded) == sum(counts.values())  # every message, on every channel, decoded
    wrench = by_topic["/bayes_proprio/ukf/contact_force"]
    assert all(m.header.frame_id for m in wrench)
    assert all(np.isfinite([m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]).all() for m in wrench)
    path_msgs = by_topic["/bayes_proprio/ukf/backbone"]
    assert path_msgs and all(len(m.poses) > 1 for m in path_msgs)
    # the backbone starts at the base, in metres
    p0 = path_msgs[0].poses[0].pose.position
    assert abs(p0.x) < 1e-9 and abs(p0.y) < 1e-9 and abs(p0.z) < 1e-9
    assert max(abs(m.poses[-1].pose.position.z) for m in path_msgs) < 0.1


def test_streams_round_trip_through_import_rosbag(session, tmp_path):
    path, k = session
    bag = tmp_path / "bag"
    export_session(path, "mcap", bag, ExportOptions(estimates=()))
    out = tmp_path / "back.h5"
    import_rosbag(
        bag,
        out,
        k["design"].toml_text,
        k["design"].name,
        topics=RosTopics(wrench="/ft_sensor/wrench", tension="/cables/tension", displacement="/cables/displacement"),
        tension_field="effort",
        displacement_field="position",
    )
    s = read_session(out)
    np.testing.assert_allclose(s.streams[Stream.WRENCH].values, k["wrench"], atol=1e-12)
    np.testing.assert_allclose(s.streams[Stream.WRENCH].t, k["tw"], atol=1e-9)
    np.testing.assert_allclose(s.streams[Stream.DISPLACEMENT].values, k["disp"], atol=1e-12)
    np.testing.assert_allclose(s.streams[Stream.TENSION].values, k["tension"], atol=0)


def test_csv_round_trip_and_estimates(session, tmp_path):
    path, k = session
    out = tmp_path / "csv"
    res = export_session(path, "csv", out)
    assert res.counts["wrench.csv"] == 200 and res.counts["estimates_ukf.csv"] == N_EST
    back = tmp_path / "back.h5"
    import_csv(out, back, k["design"].toml_text, k["design"].name)
    s = read_session(back)
    np.testing.assert_allclose(s.streams[Stream.WRENCH].values, k["wrench"], rtol=1e-9)
    np.testing.assert_allclose(s.streams[Stream.TENSION].t, k["tt"], atol=1e-9)
    import csv

    with open(out / "estimates_ukf.csv") as fh:
        rows = [r for r in csv.reader(line for line in fh if not line.startswith("#"))]
    head, data = rows[0], np.array(rows[1:], float)
    assert head[:7] == ["t", "Fx [N]", "Fy [N]", "Fz [N]", "s_c [mm]", "eta_0 [1]", "eta_1 [1]"]
    np.testing.assert_allclose(data[:, head.index("std s_c [mm]")], 0.5)
    np.testing.assert_array_equal(data[:, head.index("nis_mismatch")].astype(bool), k["mism"])
    np.testing.assert_allclose(data[:, head.index("tip_cov_0")], 0.04)


def test_bad_input(session, tmp_path):
    path, _ = session
    with pytest.raises(InputError, match="format"):
        export_session(path, "bag", tmp_path / "x")
    with pytest.raises(InputError, match="no estimate set"):
        export_session(path, "mcap", tmp_path / "x", ExportOptions(estimates=["ekf"]))
    (tmp_path / "exists").mkdir()
    with pytest.raises(InputError, match="exists"):
        export_session(path, "mcap", tmp_path / "exists")
    with pytest.raises(InputError, match="negative"):
        export_session(path, "mcap", tmp_path / "neg", ExportOptions(time_offset_s=-1.0))
    assert not (tmp_path / "neg").exists()  # checked before the bag is opened
    with pytest.raises(InputError, match="shape rate"):
        export_session(path, "mcap", tmp_path / "r", ExportOptions(shape_rate_hz=-1.0))


def test_shape_without_contact_has_no_point(session):
    _, k = session
    sh = ShapeSampler(k["design"]).shape(k["mean"][0], k["cov"][0], k["tension"][0], in_contact=False)
    assert sh.converged and np.isnan(sh.contact_point).all()
    assert sh.backbone[0] == pytest.approx([0, 0, 0]) and sh.backbone[-1, 2] > 0


def test_quaternions_rotate_as_the_matrices():
    from scipy.spatial.transform import Rotation

    from bayes_proprio.export.messages import quaternion_about_y, rotation_to_quaternion

    rng = np.random.default_rng(0)
    for R in Rotation.random(20, random_state=1).as_matrix().tolist() + [np.diag([1.0, -1, -1]).tolist()]:
        q = rotation_to_quaternion(np.array(R))
        back = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        np.testing.assert_allclose(back, R, atol=1e-12)
    phi = rng.uniform(-3, 3, 5)
    q = quaternion_about_y(phi)
    z = Rotation.from_quat(q[:, [1, 2, 3, 0]]).apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(z, np.column_stack([np.sin(phi), np.zeros(5), np.cos(phi)]), atol=1e-12)


def test_truth_of_a_simulated_session(tmp_path):
    from bayes_proprio.twin import load_scenario, simulate

    res = simulate(load_scenario("tip_load"), duration_s=0.2)
    path = res.write(tmp_path / "s.h5", overwrite=True)
    tr = read_session(path).truth
    bag = tmp_path / "bag"
    export_session(path, "mcap", bag)
    _, msgs = _read_all(bag)
    assert len(msgs["/truth/backbone"]) == len(tr) == len(msgs["/truth/contact_force"])
    R = res.design.ft_sensor.rotation
    f = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in msgs["/truth/contact_force"]])
    np.testing.assert_allclose(f, tr.contact_force @ R, atol=1e-12)  # base frame
    last = msgs["/truth/backbone"][-1][1]
    np.testing.assert_allclose(
        [last.poses[-1].pose.position.x * 1000, last.poses[-1].pose.position.z * 1000],
        tr.backbone[-1, -1, [0, 2]],
        atol=1e-9,
    )
    state = np.array([m.data for _, m in msgs["/truth/state"]])
    np.testing.assert_array_equal(state[:, 0].astype(bool), tr.in_contact)
    out = tmp_path / "csv"
    assert export_session(path, "csv", out).counts["truth.csv"] == len(tr)
    assert not (tmp_path / "nt").exists()
    export_session(path, "mcap", tmp_path / "nt", ExportOptions(truth=False, estimates=()))
    assert not any(t.startswith("/truth/") for t in _read_all(tmp_path / "nt")[0])
