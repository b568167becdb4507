"""The tracker as composed stages (`llt_jax.stages`): a new stage is one module, the chain's step and batch
run the same stage functions, and each stage's state is its own."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

import llt_jax as L
from llt_jax import stages
from training.data.simulated import simulate_session


@stages.stage
class NoOp(stages.Stateless):
    """Changes nothing: a chain with it tracks exactly as the chain without."""

    name = "no_op"

    def __call__(self, signals):
        return signals


@stages.stage
class CountFrames(stages.Stage):
    """A stage with state of its own (frames it saw) and an effect: it stops the trunk's turn."""

    name = "no_turn"
    scale: jnp.ndarray

    def init(self):
        return jnp.zeros((), jnp.int32)

    def update(self, state, signals):
        return state + 1, {**signals, "omega": self.scale * signals["omega"]}


@pytest.fixture(scope="module")
def session():
    return simulate_session(5, 0.12)  # 7 s at 25 fps


@pytest.fixture(scope="module")
def tracker(session):
    return L.make_tracker(session["template"], session["T_waist_camera"], fps=float(session["fps"]))


def _inputs(session, frames):
    return tuple(
        session[k][:frames] for k in ("markers", "marker_visible", "floor_normal_camera", "timestamps")
    )


def _step_all(tracker, markers, visible, normals, times):
    state, outs = L.init_state(tracker), []
    for i in range(len(times)):
        state, out = L.tracker_step(tracker, state, markers[i], visible[i], normals[i], times[i] - times[0])
        outs.append(out)
    return state, outs


def test_the_chain_names_its_stages_and_their_states(tracker):
    names = [s.name for s in tracker.stages]
    assert names == ["clock", "floor", "fits", "window", "llt", "trunk", "extrapolate", "plant_feet", "ik"]
    assert set(L.init_state(tracker).stages) == set(names)
    # an optional sensor is a stage present or absent, not a switch
    with_imu = L.make_tracker(tracker.template, tracker.T_waist_camera, fps=25.0, T_camera_imu=np.eye(4))
    assert [s.name for s in with_imu.stages][2:3] == ["imu"] and "imu_heading" in [
        s.name for s in with_imu.stages
    ]
    assert with_imu.imu and not tracker.imu
    planted = L.make_tracker(tracker.template, tracker.T_waist_camera, fps=25.0, plant_feet=False)
    assert "plant_feet" not in [s.name for s in planted.stages]


def test_a_new_stage_is_inserted_without_touching_the_library(session, tracker):
    inputs = _inputs(session, 90)
    base = L.track_batch(tracker, *inputs)
    same = L.track_batch(tracker.insert(NoOp(), after="llt"), *inputs)
    for a, b in zip(base, same, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a stage with state and an effect, the same in the stream and the batch
    no_turn = tracker.insert(CountFrames(scale=jnp.zeros((), jnp.float32)), before="trunk")
    batch = L.track_batch(no_turn, *inputs)
    state, stream = _step_all(no_turn, *inputs)
    assert int(state.stages["no_turn"]) == 90
    yaw = np.asarray(L.yaw_of(batch.T_world_waist[:, :3, :3]))
    np.testing.assert_allclose(yaw, 0.0, atol=1e-6)  # the trunk never turns
    assert np.abs(np.asarray(L.yaw_of(base.T_world_waist[:, :3, :3]))).max() > 1e-3  # ... where it did
    np.testing.assert_allclose(np.stack([o.T_world_waist for o in stream]), batch.T_world_waist, atol=1e-4)


def test_insert_refuses_what_it_cannot_place(tracker):
    with pytest.raises(ValueError, match="no stage 'nowhere'"):
        tracker.insert(NoOp(), after="nowhere")
    with pytest.raises(ValueError, match="exactly one"):
        tracker.insert(NoOp())
    with pytest.raises(ValueError, match="unique"):
        tracker.insert(NoOp(), after="llt").insert(NoOp(), after="trunk")


def test_the_trunk_only_batch_drops_the_leg_stages(session, tracker):
    inputs = _inputs(session, 60)
    full, trunk = L.track_batch(tracker, *inputs), L.track_batch(tracker, *inputs, legs=False)
    np.testing.assert_array_equal(np.asarray(full.T_world_waist), np.asarray(trunk.T_world_waist))
    np.testing.assert_allclose(trunk.Ts_waist_foot, np.broadcast_to(tracker.Ts_neutral, (60, 2, 4, 4)))
    assert not np.asarray(trunk.contact).any()


def test_the_numpy_integration_is_the_jax_one():
    rng = np.random.default_rng(0)
    labels = rng.normal(0.0, [1.0, 0.3, 0.05], (200, 3))
    dt = rng.uniform(0.02, 0.05, 200)
    p, yaw = L.integrate_labels_np(labels, dt, p0=(0.3, -1.0), yaw0=0.4)
    p_jax, yaw_jax = L.integrate_labels(
        jnp.asarray(labels), jnp.asarray(dt), p0=jnp.array([0.3, -1.0]), yaw0=0.4
    )
    np.testing.assert_allclose(p, p_jax, atol=1e-9)
    np.testing.assert_allclose(yaw, yaw_jax, atol=1e-12)
    # the path on given headings is the same function
    np.testing.assert_allclose(
        L.integrate_path(
            jnp.asarray(labels[:, :2]), jnp.asarray(dt), jnp.asarray(yaw[:-1]), jnp.array([0.3, -1.0])
        ),
        p,
        atol=1e-9,
    )
