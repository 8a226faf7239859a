"""server/viser_view.py without a browser: poses, tiles, markers, callbacks, never blocking."""
from __future__ import annotations

import math
import time

import mujoco
import numpy as np
import pytest

from server.viser_view import (
    MAP_CENTER, MAP_HALF, TILE_MAX, ViserView, _clean, interior_point, ramp, tilt_plane_point, triangulate)
from tests.test_web_support import cartesian_geometry, free_port, real_geometry, spherical_geometry

# A small body of every primitive the view draws, with a free root, two servos and an
# accelerometer whose y axis points backwards (like the Bioloid's, docs/sim.md).
FIXTURE_MJCF = """
<mujoco model="fixture">
  <worldbody>
    <geom name="floor" type="plane" size="1 1 0.1"/>
    <body name="torso" pos="0 0 0.3">
      <freejoint name="root"/>
      <geom name="chest" type="box" size="0.04 0.05 0.06" rgba="0.8 0.2 0.2 1"/>
      <geom name="head" type="sphere" pos="0 0 0.09" size="0.03"/>
      <geom name="belt" type="ellipsoid" pos="0 0 -0.07" size="0.03 0.05 0.015"/>
      <site name="imu" pos="0 0 0.02" euler="0 0 90"/>
      <body name="arm" pos="0 0.07 0.04">
        <joint name="shoulder" type="hinge" axis="0 1 0"/>
        <geom name="upper_arm" type="capsule" fromto="0 0 0 0 0 -0.1" size="0.012"/>
      </body>
      <body name="leg" pos="0 0.03 -0.09">
        <joint name="hip" type="hinge" axis="0 1 0"/>
        <geom name="thigh" type="cylinder" fromto="0 0 0 0 0 -0.12" size="0.015"/>
      </body>
      <geom name="hidden" type="box" size="0.01 0.01 0.01" group="3"/>
    </body>
  </worldbody>
  <actuator>
    <position joint="shoulder"/>
    <position joint="hip"/>
  </actuator>
  <sensor><accelerometer site="imu"/></sensor>
</mujoco>
"""


def tri_area(a, b, c) -> float:
    return 0.5 * abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def wait_frames(view: ViserView, n: int = 1, timeout: float = 5.0) -> None:
    start = view.frames
    end = time.monotonic() + timeout
    while view.frames < start + n:
        assert time.monotonic() < end, "the update thread pushed nothing"
        assert view.errors == 0, "the update thread raised"
        time.sleep(0.01)


@pytest.fixture
def view():
    v = ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, cartesian_geometry(5, 5, unreachable=((1, 1),)))
    yield v
    v.close()


def test_draws_every_visible_geom_at_its_forward_kinematics_pose_over_the_origin(view):
    model = mujoco.MjModel.from_xml_string(FIXTURE_MJCF)
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    qpos[:3] = [0.1, -0.2, 0.25]
    qpos[3:7] = np.array([0.9, 0.1, 0.3, -0.2]) / np.linalg.norm([0.9, 0.1, 0.3, -0.2])
    qpos[7:9] = [0.7, -0.4]
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)

    view.update_pose(qpos=qpos)
    wait_frames(view)
    # Plane and the group-3 geom are not drawn; box, sphere, ellipsoid, capsule, cylinder are.
    names = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in view._robot.geoms}
    assert names == {"chest", "head", "belt", "upper_arm", "thigh"}
    q = np.zeros(4)
    torso = data.xpos[model.body("torso").id]
    shift = np.array([torso[0], torso[1], 0.0])  # drawn over the origin, height kept
    for h, g in zip(view._geom_handles, view._robot.geoms):
        np.testing.assert_allclose(h.position, data.geom_xpos[g] - shift, atol=1e-6)
        mujoco.mju_mat2Quat(q, data.geom_xmat[g])
        assert abs(abs(float(np.dot(h.wxyz, q))) - 1) < 1e-6  # same rotation (q and -q alike)


def test_joints_and_tilt_put_the_body_on_the_floor_in_that_tilt(view):
    for tilt in ([0.0, -1.0], [0.0, 1.0], [0.6, 0.2], [0.0, 0.0]):
        view.update_pose([0.5, -0.3], tilt=np.array(tilt))
        wait_frames(view)
        r = view._robot
        up = r.tilt()  # what its accelerometer would now read
        expect = np.array([tilt[0], tilt[1], math.sqrt(max(0.0, 1 - tilt[0] ** 2 - tilt[1] ** 2))])
        np.testing.assert_allclose(up, expect, atol=1e-6)
        np.testing.assert_allclose(r.data.qpos[7:9], [0.5, -0.3])
        from server.viser_view import _lowest_point
        assert abs(_lowest_point(r.model, r.data, r.geoms)) < 1e-9  # resting on the floor


def test_bad_samples_are_refused_by_the_update_thread_not_the_caller(view):
    view.update_pose(qpos=np.zeros(3))  # wrong length: must not raise here
    end = time.monotonic() + 5
    while view.errors == 0 and time.monotonic() < end:
        time.sleep(0.01)
    assert view.errors == 1
    view.errors = 0
    view.update_pose([0.1, 0.2], tilt=[0.0, -1.0])  # and it keeps going
    wait_frames(view)


def test_updates_only_store_and_bursts_are_coalesced(view):
    n = len(view._tiles)
    mass, v_s = np.arange(n, dtype=float), np.linspace(0, 1, n)
    t0 = time.perf_counter()
    for i in range(5000):
        view.update_pose([0.001 * i, 0.0], tilt=(0.0, -1.0))
        view.update_maps(mass, v_s, i % n, (i + 1) % n)
    spent = time.perf_counter() - t0
    assert spent / 10000 < 1e-4, f"{spent / 10000 * 1e6:.0f} us per call is not 'just store'"
    f0 = view.frames
    time.sleep(0.5)
    # 20 Hz at most, however fast the daemon calls.
    assert view.frames - f0 <= 0.5 * 20 + 2
    wait_frames(view, 0)
    assert view.maps_pushed is not None and view.maps_pushed[2] == 4999 % n


def tile_tops(view):
    return np.array([h.vertices[:, 2].max() for h in view._tile_handles])


def test_tiles_height_is_vs_and_colour_is_mass_with_markers(view):
    n = len(view._tiles)
    assert n == 24  # one corner is unreachable
    rng = np.random.default_rng(3)
    mass, v_s = rng.exponential(2.0, n), rng.random(n)
    view.update_maps(mass, v_s, state=5, goal=17)
    wait_frames(view)
    tops = tile_tops(view)
    assert list(np.argsort(tops)) == list(np.argsort(v_s))
    assert tops.max() == pytest.approx(TILE_MAX, abs=1e-6)
    assert tuple(view._tile_handles[int(np.argmax(mass))].color) == ramp(1.0)
    assert tuple(view._tile_handles[int(np.argmin(mass))].color) != ramp(1.0)
    for marker, i in ((view._marker_state, 5), (view._marker_goal, 17)):
        assert marker.visible
        xy = (np.asarray(marker.position)[:2] - MAP_CENTER[:2]) / MAP_HALF
        s = cartesian_geometry(5, 5, unreachable=((1, 1),))["states"][i]
        assert s["polygon"][0][0] <= xy[0] <= s["polygon"][1][0] and s["polygon"][0][1] <= xy[1] <= s["polygon"][2][1]
        assert marker.position[2] > tops[i]
    with pytest.raises(ValueError):
        view._push_maps(mass[:-1], v_s, None, None)


@pytest.mark.parametrize("source", ["helper", "brain"])
def test_spherical_tiles_lie_on_the_hemisphere(source):
    geo = spherical_geometry(13, 3) if source == "helper" else real_geometry("13x3s")
    if geo is None:
        pytest.skip("brain is not importable yet")
    with ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, geo) as v:
        n = len(geo["states"])
        v.update_maps(np.ones(n), np.zeros(n), None, None)  # all tiles at the lowest height
        wait_frames(v)
        for h in v._tile_handles:
            radius = np.linalg.norm(np.asarray(h.vertices) - MAP_CENTER, axis=1)
            assert radius.min() >= MAP_HALF - 1e-6 and radius.max() <= MAP_HALF + 0.01
        # Together the tops cover the hemisphere: their plane areas add up to the unit disk.
        area = 0.0
        for t in v._tiles:
            p = t.plane
            for a, b, c in t.faces[:-2 * t.nb]:
                area += tri_area(p[a], p[b], p[c])
        assert area == pytest.approx(math.pi, rel=0.03)


def test_three_layer_grid_gets_three_maps():
    geo = cartesian_geometry(5, 5, 3)
    with ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, geo) as v:
        ys = {}
        for s, h in zip(geo["states"], v._tile_handles):
            ys.setdefault(s["layer"], []).append(np.asarray(h.vertices)[:, 1].mean())
        centres = [np.mean(ys[layer]) for layer in range(3)]
        assert centres[0] < centres[1] < centres[2]
        assert min(np.diff(centres)) > 0.3  # side by side, not overlapping


def test_triangulation_of_a_concave_ring_sector():
    # A 120-degree annular sector: concave, its centroid lies outside it.
    arc = np.linspace(0, 2 * math.pi / 3, 9)
    poly = [[math.cos(a), math.sin(a)] for a in arc] + [[0.8 * math.cos(a), 0.8 * math.sin(a)] for a in arc[::-1]]
    a = _clean(poly)
    tris = triangulate(a)
    area = sum(tri_area(a[i], a[j], a[k]) for i, j, k in tris)
    poly_area = 0.5 * abs(np.sum(a[:, 0] * np.roll(a[:, 1], -1) - np.roll(a[:, 0], -1) * a[:, 1]))
    assert area == pytest.approx(poly_area, rel=1e-9)
    p = interior_point(poly)
    assert 0.8 < np.linalg.norm(p) < 1.0 and 0 < math.atan2(p[1], p[0]) < 2 * math.pi / 3


def test_gui_callbacks_get_rest_bodies():
    calls = []
    v = ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, cartesian_geometry(3, 3),
                  on_pause=lambda: calls.append("pause"), on_resume=lambda: calls.append("resume"),
                  on_goto=calls.append)
    try:
        v._call("pause")
        v._call("resume")
        v._dd_posture.value = "sitting"
        v._call("goto", {"posture": v._dd_posture.value})
        v._tile_clicked(4)(None)
        assert calls == ["pause", "resume", {"posture": "sitting"}, {"state": 4}]
        # A failing callback is logged, never raised into viser's thread.
        v._callbacks["pause"] = lambda: 1 / 0
        v._call("pause")
    finally:
        v.close()


@pytest.mark.parametrize("grid", ["13x3s", "13x6S"])
def test_tilt_lands_where_the_brain_projects_it(grid):
    try:
        from brain.states import make_space
    except ImportError:
        pytest.skip("brain is not importable yet")
    space = make_space(grid)
    geo = space.describe()
    rng = np.random.default_rng(0)
    for _ in range(50):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        if grid.endswith("s"):
            u[2] = abs(u[2])  # the 2-axis hemisphere
        tilt = u if grid.endswith("S") else u[:2]
        np.testing.assert_allclose(tilt_plane_point(geo, tilt), space.project(tilt), atol=1e-9)


def test_feed_takes_protocol_messages_and_keeps_the_newest():
    import json

    geo = cartesian_geometry(3, 3)
    model = mujoco.MjModel.from_xml_string(FIXTURE_MJCF)
    exact = model.qpos0.copy()
    exact[7:9] = [0.3, -0.6]
    with ViserView("127.0.0.1", free_port(), model, None, qpos_source=lambda: exact) as v:
        n = 9
        v.feed(json.dumps({"type": "hello", "geometry": geo, "status": {"mode": "paused", "iteration": 7,
                                                                        "state": 1, "goal": 2},
                           "maps": {"mass": [0.0] * n, "v_s": [0.0] * n, "p_fail": [1.0] * n}}))
        for it in (8, 9):  # only the newest iteration is drawn
            v.feed(json.dumps({"type": "iteration", "iteration": it, "state": it - 5, "goal": 0,
                               "next_goal": it - 4, "mode": "learning",
                               "maps": {"mass": list(range(n)), "v_s": [it] * n, "p_fail": [0.5] * n}}))
        v.feed({"type": "live", "t": 1.0, "g": [0, 0], "tilt": [0.0, -1.0], "joints": [9.0, 9.0]})
        v.feed({"type": "status", "mode": "goto"})
        end = time.monotonic() + 5
        while (v.maps_pushed is None or v._status.get("mode") != "goto") and time.monotonic() < end:
            time.sleep(0.01)
        assert v.errors == 0
        assert len(v._tiles) == n  # the hello's geometry was taken
        mass, v_s, state, goal = v.maps_pushed
        assert (state, goal) == (4, 5) and v_s[0] == 9
        assert v._status == {"mode": "goto", "iteration": 9, "state": 4, "goal": 5}
        np.testing.assert_allclose(v._robot.data.qpos, exact)  # qpos_source wins over joints


def test_replay_slider_holds_a_pose_of_the_last_100_iterations():
    from server.viser_view import REPLAY_POSES

    v = ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, cartesian_geometry(3, 3), rate_hz=1000)
    try:
        def joints(i: int) -> list[float]:
            return [0.004 * i, -0.003 * i]

        for i in range(1, 121):  # each iteration arrives with the pose observed then
            v.update_pose(joints(i), tilt=[0.0, -1.0])
            v.update_status({"mode": "learning", "iteration": i})
            wait_frames(v)
        assert len(v.history) == REPLAY_POSES == 100
        assert [it for it, _ in v.history] == list(range(21, 121))
        assert "100 iterations kept" in v._replay_md.content
        # Moving the slider leaves Live and draws the pose of that many iterations back.
        v._replay_slider.value = -7
        wait_frames(v)
        assert v._replay_live.value is False and v.replayed == 113
        np.testing.assert_allclose(v._robot.data.qpos[7:9], joints(113))
        # New iterations neither move the drawn robot nor shift what the slider points at.
        v.update_pose(joints(121), tilt=[0.0, -1.0])
        v.update_status({"iteration": 121})
        wait_frames(v)
        np.testing.assert_allclose(v._robot.data.qpos[7:9], joints(113))
        v._replay_slider.value = -99
        wait_frames(v)
        assert v.replayed == 21 and "iteration **21**" in v._replay_md.content
        np.testing.assert_allclose(v._robot.data.qpos[7:9], joints(21))
        # Live again: the newest pose, and the history has gone on meanwhile.
        v._replay_live.value = True
        wait_frames(v)
        assert v.replayed is None and v.history[-1][0] == 121
        np.testing.assert_allclose(v._robot.data.qpos[7:9], joints(121))
        assert v.errors == 0
    finally:
        v.close()


def test_replay_needs_an_authorized_client():
    v = ViserView("127.0.0.1", free_port(), FIXTURE_MJCF, cartesian_geometry(3, 3),
                  control_header=("x-curiosom-view", "secret"))
    try:
        v._replay_slider.value = -3  # a change with no authenticated client behind it
        time.sleep(0.2)
        assert v.replayed is None and v.refused == 1
    finally:
        v.close()


def test_a_viser_without_the_internals_the_guard_needs_is_not_started(monkeypatch) -> None:
    """Fails closed: if viser's dispatch cannot be wrapped, no view (and no open port) at all."""
    import socket

    import viser

    from hardware.sim import CRAWLER_XML
    from server.viser_view import ViserView

    orig = viser.ViserServer.__init__

    def without_dispatch(self, *a, **kw):
        orig(self, *a, **kw)
        self._websock_server._handle_incoming_message = None  # as if a new viser renamed it

    monkeypatch.setattr(viser.ViserServer, "__init__", without_dispatch)
    port = free_port()
    with pytest.raises(RuntimeError, match="cannot guard"):
        ViserView("127.0.0.1", port, CRAWLER_XML, control_header=("x", "y"))
    with socket.socket() as s:  # the port was given back
        assert s.connect_ex(("127.0.0.1", port)) != 0
