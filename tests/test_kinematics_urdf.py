"""URDF (and MJCF) loading through pytorch-kinematics: JAX FK equals pytorch-kinematics FK to 1e-5."""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import pytorch_kinematics as pk
import torch

import kinematics as kin

FK_TOL = 1e-5


def _pk_all(chain, q: np.ndarray, names) -> np.ndarray:
    out = chain.forward_kinematics(torch.tensor(q, dtype=torch.float32))
    return np.stack([out[n].get_matrix().numpy() for n in names], axis=1)


def test_shipped_template_urdf_matches_template_and_pytorch_kinematics():
    path = kin.template_urdf_path()
    sk = kin.skeleton_from_urdf(path)
    template = kin.template_skeleton()
    assert sk.joint_names == template.joint_names and sk.legs == template.legs
    np.testing.assert_allclose(sk.T_parent_link, template.T_parent_link, atol=1e-7)
    np.testing.assert_allclose(sk.lower, template.lower, atol=1e-7)
    chain = pk.build_chain_from_urdf(path.read_text())
    q = np.asarray(kin.sample_angles(sk, jax.random.key(0), (64,)))
    ours = np.asarray(kin.forward_kinematics(sk, jnp.asarray(q)))
    np.testing.assert_allclose(ours, _pk_all(chain, q, sk.link_names), atol=FK_TOL)
    # IK works on the loaded chain (analytic guess from its leg table).
    T = kin.foot_poses(sk, jnp.asarray(q))
    dp, dr = kin.pose_error(sk, kin.solve_ik(sk, T), T)
    assert float(dp.max()) < 1e-3 and float(dr.max()) < np.radians(0.5)


OBLIQUE_URDF = """<robot name="oblique">
  <link name="base"/><link name="a"/><link name="b"/><link name="left_foot"/>
  <link name="c"/><link name="right_foot"/><link name="marker"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="a"/>
    <origin xyz="0.1 0.2 -0.05" rpy="0.3 -0.2 0.5"/><axis xyz="0.3 0.4 0.866"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="a"/><child link="b"/>
    <origin xyz="0 0 -0.4" rpy="-0.1 0.7 0"/><axis xyz="1 0 0"/>
    <limit lower="-1.5" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="j3" type="continuous"><parent link="b"/><child link="left_foot"/>
    <origin xyz="0.05 0 -0.4" rpy="0 0 1.2"/><axis xyz="0 1 1"/></joint>
  <joint name="fixed1" type="fixed"><parent link="base"/><child link="c"/>
    <origin xyz="0 -0.2 0" rpy="0.1 0.2 0.3"/></joint>
  <joint name="j4" type="revolute"><parent link="c"/><child link="right_foot"/>
    <origin xyz="0 0 -0.8" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-2" upper="2" effort="1" velocity="1"/></joint>
  <joint name="fixed2" type="fixed"><parent link="right_foot"/><child link="marker"/>
    <origin xyz="0.2 0 0" rpy="0 0.4 0"/></joint>
</robot>"""


def test_oblique_urdf_fk_matches_pytorch_kinematics():
    """Rotated offsets, oblique axes, a continuous joint and fixed frames."""
    sk = kin.skeleton_from_urdf(OBLIQUE_URDF)
    assert sk.legs is None and sk.n_joints == 4
    chain = pk.build_chain_from_urdf(OBLIQUE_URDF)
    assert list(chain.get_joint_parameter_names()) == list(sk.joint_names)
    q = np.random.default_rng(0).uniform(-1.0, 1.0, (32, 4)).astype(np.float32)
    ours = np.asarray(kin.forward_kinematics(sk, jnp.asarray(q)))
    np.testing.assert_allclose(ours, _pk_all(chain, q, sk.link_names), atol=FK_TOL)
    # And back out as URDF: the same chain again.
    again = kin.skeleton_from_urdf(kin.skeleton_to_urdf(sk))
    np.testing.assert_allclose(kin.forward_kinematics(again, jnp.asarray(q)), ours, atol=FK_TOL)


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.urdf"):
        kin.skeleton_from_urdf(tmp_path / "missing.urdf")
    with pytest.raises(ValueError, match="foot frame 'toe'"):
        kin.skeleton_from_urdf(OBLIQUE_URDF, feet=("toe", "right_foot"))
    prismatic = OBLIQUE_URDF.replace('name="j4" type="revolute"', 'name="j4" type="prismatic"')
    with pytest.raises(ValueError, match="j4"):
        kin.skeleton_from_urdf(prismatic)


@pytest.mark.skipif(
    importlib.util.find_spec("mujoco") is None, reason="MJCF parsing needs mujoco (not installed)"
)
def test_mjcf_matches_pytorch_kinematics():
    mjcf = """<mujoco><worldbody><body name="pelvis">
      <body name="left_foot" pos="0 0.1 -0.9"><joint name="l" type="hinge" axis="0 1 0" range="-1 1"/></body>
      <body name="right_foot" pos="0 -0.1 -0.9"><joint name="r" type="hinge" axis="0 1 0" range="-1 1"/></body>
    </body></worldbody></mujoco>"""
    sk = kin.skeleton_from_mjcf(mjcf)
    chain = pk.build_chain_from_mjcf(mjcf)
    q = np.random.default_rng(1).uniform(-1, 1, (8, sk.n_joints)).astype(np.float32)
    ours = np.asarray(kin.forward_kinematics(sk, jnp.asarray(q)))
    np.testing.assert_allclose(ours, _pk_all(chain, q, sk.link_names), atol=FK_TOL)
