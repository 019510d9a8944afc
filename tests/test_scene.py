"""stages.common.scene: one box type, time conversion, the Panda for Foxglove and Rerun."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from stages.common import scene, se3


def test_one_box_type_for_instances_and_simulate():
    from stages.common.activity import Box as InstancesBox
    from stages.simulate.model import StaticBox

    assert InstancesBox is scene.Box and StaticBox is scene.Box


def test_seconds_to_nanoseconds_rounds_to_nearest():
    assert scene.ns(0.1 + 0.2) == 300_000_000
    assert scene.ns_array([0.0, 1e-9 * 0.6, 2.5]).tolist() == [0, 1, 2_500_000_000]


def test_robot_description_embeds_every_visual_mesh():
    urdf = scene.robot_description_urdf()
    root = ET.fromstring(urdf)
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert len(meshes) >= 10
    assert all(m.startswith("data:model/stl;base64,") for m in meshes)
    assert "package://" not in urdf
    links_with_visual = {ln.get("name") for ln in root.iter("link")
                         if ln.find("visual") is not None}
    assert {"panda_link0", "panda_link7", "panda_hand"} <= links_with_visual


def test_link_chain_composes_to_the_planning_model_tool_pose():
    """world -> link0 -> ... -> panda_hand_tcp from the tf triples equals PandaModel.fk."""
    from stages.common.robot import load_panda

    panda = load_panda()
    links = scene.robot_links()
    rng = np.random.default_rng(7)
    Q = rng.uniform(panda.lower, panda.upper, size=(5, 7))
    L = links.transforms(np.c_[Q, np.full((5, 2), 0.02)])
    parent = {c: (p, k) for k, (p, c) in enumerate(links.pairs)}
    assert {"panda_leftfinger", "panda_rightfinger", "panda_hand_tcp"} <= set(parent)
    for n, q in enumerate(Q):
        T = np.eye(4)
        f = "panda_hand_tcp"
        while f != "panda_link0":
            p, k = parent[f]
            T = L[n, k] @ T
            f = p
        np.testing.assert_allclose(T, panda.fk(q), atol=1e-12)


def test_robot_on_an_mcap_is_deterministic_and_complete(tmp_path):
    from pipeline.artifacts import McapReader, McapWriter

    base = se3.trans(0.1, -0.2, 0.0) @ se3.rot_z(0.3)
    q = np.c_[np.linspace(-0.5, 0.5, 4)[:, None] * np.ones((4, 7)), np.full((4, 2), 0.03)]
    paths = []
    for k in range(2):
        p = tmp_path / f"r{k}.mcap"
        with McapWriter(p, meta={"stage": "test"}) as w:
            scene.write_robot_description(w)
            t = [scene.ns(0.1 * i) for i in range(4)]
            for ti, msg in zip(t, scene.robot_tf_messages(t, q, base), strict=True):
                w.message("/tf", "FrameTransformsChannel", msg, ti)
        paths.append(p)
    assert paths[0].read_bytes() == paths[1].read_bytes()

    r = McapReader(paths[0])
    (_t, desc), = r.json(scene.TOPIC_ROBOT_DESCRIPTION)
    assert desc["data"] == scene.robot_description_urdf()
    tfs = r.messages("/tf")
    assert len(tfs) == 4
    children = {tr.child_frame_id for tr in tfs[0][1].transforms}
    (_t, model), = r.messages(scene.TOPIC_ROBOT_MODEL)
    mesh_frames = {e.frame_id for e in model.entities}
    assert mesh_frames and mesh_frames <= children | {"panda_link0"}
    assert all(m.data[:5] != b"" and m.media_type == "model/stl"
               for e in model.entities for m in e.models)
    first = tfs[0][1].transforms[0]
    assert (first.parent_frame_id, first.child_frame_id) == ("world", "panda_link0")
    assert first.translation.x == pytest.approx(0.1) and first.translation.y == pytest.approx(-0.2)

    from mcap.reader import make_reader

    with open(paths[0], "rb") as f:
        atts = list(make_reader(f).iter_attachments())
    assert [a.name for a in atts] == [scene.URDF_ATTACHMENT]
    assert atts[0].data.decode() == scene.robot_description_urdf()


def test_contacts_shown_only_while_their_episode_lasts():
    from types import SimpleNamespace as NS

    from stages.simulate.io import _contact_frames

    a, b = NS(t_start_s=1.0, t_end_s=2.0), NS(t_start_s=1.5, t_end_s=3.0)
    frames = [(t, [id(c) for c in act]) for t, act in _contact_frames([a, b])]
    assert frames == [(1.0, [id(a)]), (1.5, [id(a), id(b)]), (2.0, [id(b)]), (3.0, [])]


def test_no_timeline_leaks_between_files_of_one_recording(tmp_path):
    """A stage run after another in the same thread on the same recording id (plan, then
    simulate) must not stamp its events with the first one's timeline."""
    import rerun as rr
    from rerun.chunk import RrdReader

    from pipeline.artifacts import open_rrd

    with open_rrd(tmp_path / "a.rrd", "act") as rec:
        rec.set_time("plan_step", sequence=19484)
        rec.log("/a/events", rr.TextLog("plan"))
    with open_rrd(tmp_path / "b.rrd", "act") as rec:
        rec.set_time("sim_time", duration=1.0)
        rec.log("/b/events", rr.TextLog("sim"))
    timelines = set()
    for ch in RrdReader(tmp_path / "b.rrd").store().stream():
        if str(ch.entity_path) == "/b/events":
            timelines |= set(ch.to_record_batch().schema.names)
    assert any("sim_time" in n for n in timelines), timelines
    assert not any("plan_step" in n for n in timelines), timelines


def test_robot_tf_messages_extras_batched_as_one_by_one():
    """The extra transforms of every sample are converted in one batch: each message's
    bytes are those of the robot's own items followed by ``frame_transform_items`` of its
    extras (a protobuf repeated field: the encodings concatenate)."""
    from foxglove.messages import FrameTransforms

    rng = np.random.default_rng(5)
    N = 12
    q = np.c_[rng.uniform(-1.0, 1.0, (N, 7)), np.full((N, 2), 0.02)]
    tn = [int(k * 1e7) for k in range(N)]
    extra = []
    for _k in range(N):  # 0 to 3 moved objects per sample, any rotation
        n = int(rng.integers(0, 4))
        Ts = np.tile(np.eye(4), (n, 1, 1))
        Ts[:, :3, :3] = se3.exp_so3(rng.normal(0.0, 2.0, (n, 3)))
        Ts[:, :3, 3] = rng.normal(0.0, 1.0, (n, 3))
        extra.append([("world", f"brick_{c}", Ts[c]) for c in range(n)])
    got = scene.robot_tf_messages(tn, q, np.eye(4), "world", extra=extra)
    bare = scene.robot_tf_messages(tn, q, np.eye(4), "world")
    assert sum(len(e) for e in extra) > N
    for k in range(N):
        own = FrameTransforms(transforms=scene.frame_transform_items(tn[k], extra[k]))
        assert got[k].encode() == bare[k].encode() + (own.encode() if extra[k] else b"")
