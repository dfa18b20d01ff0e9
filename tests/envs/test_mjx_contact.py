"""envs.mjx_contact: MJX plane–capsule contact frames equal C MuJoCo's, so Ant's steps match C.

Float64 only (1e-12 tolerances): the float32 suite runs this module in its own float64 process
(tests/test_side_runs.py), since jax's x64 flag cannot be flipped safely inside one process.
"""

import jax
import pytest

from conftest import X64

pytestmark = pytest.mark.skipif(not X64, reason="float64 only; run by test_side_runs.py")

import importlib.util  # noqa: E402
import os  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402
from mujoco.mjx._src import collision_driver, collision_primitive  # noqa: E402
from mujoco.mjx._src.types import GeomType  # noqa: E402

from envs import mjx_contact, mjx_version  # noqa: E402

KEY = (GeomType.PLANE, GeomType.CAPSULE)

# A capsule above a plane. The large margin makes C MuJoCo report both end-sphere contacts at any
# orientation, in the order MJX returns them: the +axis end, then the -axis end.
CAPSULE_XML = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 .1" margin="10"/>
    <body pos="0.3 -0.2 0.5"><freejoint/><geom type="capsule" size="0.08 0.2" margin="10"/></body>
  </worldbody>
</mujoco>
"""


def _quat(axis, angle):
  axis = np.asarray(axis, float) / np.linalg.norm(axis)
  return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


def _tilt(angle, azimuth_deg):
  """Quaternion tilting the capsule's z axis by ``angle`` (rad) from +z, about a horizontal axis."""
  az = np.radians(azimuth_deg)
  return _quat([np.cos(az), np.sin(az), 0.0], angle)


_RANDOM = np.random.default_rng(7).normal(size=(4, 4))
FLAT = _quat([1, 0, 0], 0.0)
PLANE_TILTED = _quat([1, 0.5, 0], np.radians(20))

# (name, capsule quaternion, plane quaternion, within 30 degrees of the plane normal?)
CASES = [
    ("exactly_vertical", FLAT, FLAT, True),
    ("upside_down", _quat([1, 0, 0], np.pi), FLAT, True),
    ("tilt_1e-16_below_mjMINVAL", _tilt(1e-16, 30), FLAT, True),
    ("tilt_3e-15_above_mjMINVAL", _tilt(3e-15, 200), FLAT, True),
    ("tilt_1e-9", _tilt(1e-9, 0), FLAT, True),
    ("tilt_1e-4", _tilt(1e-4, 135), FLAT, True),
    ("tilt_5deg", _tilt(np.radians(5), 0), FLAT, True),
    ("tilt_20deg", _tilt(np.radians(20), 250), FLAT, True),
    ("tilt_29deg", _tilt(np.radians(29), 90), FLAT, True),
    ("tilt_175deg", _tilt(np.radians(175), 45), FLAT, True),
    ("tilt_31deg", _tilt(np.radians(31), 10), FLAT, False),
    ("tilt_45deg", _tilt(np.radians(45), 300), FLAT, False),
    ("tilt_80deg", _tilt(np.radians(80), 160), FLAT, False),
    ("horizontal_x", _quat([0, 1, 0], np.pi / 2), FLAT, False),
    ("horizontal_y", _quat([1, 0, 0], np.pi / 2), FLAT, False),
    ("horizontal_diagonal", _tilt(np.pi / 2, 45), FLAT, False),
    *[(f"random_{i}", q / np.linalg.norm(q), FLAT, None) for i, q in enumerate(_RANDOM)],
    ("tilted_plane_vertical_capsule", FLAT, PLANE_TILTED, True),
    ("tilted_plane_tilt_10deg", _tilt(np.radians(10), 60), PLANE_TILTED, True),
    ("tilted_plane_tilt_60deg", _tilt(np.radians(60), 200), PLANE_TILTED, False),
]
CASE_IDS = [c[0] for c in CASES]


@pytest.fixture(scope="module")
def capsule():
  """C model, MJX model, and jitted stock/fixed colliders on the (floor, capsule) pair."""
  m = mujoco.MjModel.from_xml_string(CAPSULE_XML)
  mx = mjx.put_model(m, impl="jax")
  geom = jnp.array([[0, 1]])
  stock = jax.jit(lambda dx: collision_primitive.plane_capsule(mx, dx, None, geom))
  fixed = jax.jit(lambda dx: mjx_contact.plane_capsule(mx, dx, None, geom))
  return m, mx, stock, fixed


def _c_contacts(m, capsule_quat, plane_quat):
  """C MuJoCo's mj_forward for one pose: (its MjData, the MjData as MJX Data)."""
  m.geom_quat[0] = plane_quat
  d = mujoco.MjData(m)
  d.qpos[3:7] = capsule_quat
  mujoco.mj_forward(m, d)
  assert d.ncon == 2
  return d, mjx.put_data(m, d, impl="jax")


def _capsule_angle_to_normal(d):
  n, axis = d.geom_xmat[0].reshape(3, 3)[:, 2], d.geom_xmat[1].reshape(3, 3)[:, 2]
  return np.degrees(np.arccos(np.clip(abs(n @ axis), 0.0, 1.0)))


@pytest.mark.parametrize("name,capsule_quat,plane_quat,near_normal", CASES, ids=CASE_IDS)
def test_fixed_collider_frames_equal_c_mujoco_contact_frames(capsule, name, capsule_quat,
                                                             plane_quat, near_normal):
  m, _, stock, fixed = capsule
  d, dx = _c_contacts(m, capsule_quat, plane_quat)
  if near_normal is not None:
    assert (_capsule_angle_to_normal(d) < 30) == near_normal
  dist, pos, frame = (np.asarray(x) for x in fixed(dx))
  np.testing.assert_allclose(frame, d.contact.frame.reshape(2, 3, 3), rtol=0, atol=1e-12)
  # Only the frame changes: distance and position are those of C MuJoCo and of stock MJX.
  np.testing.assert_allclose(dist, d.contact.dist, rtol=0, atol=1e-12)
  np.testing.assert_allclose(pos, d.contact.pos, rtol=0, atol=1e-12)
  stock_dist, stock_pos, _ = stock(dx)
  np.testing.assert_array_equal(dist, stock_dist)
  np.testing.assert_array_equal(pos, stock_pos)


def test_stock_mjx_frames_differ_from_c_within_30_degrees_of_the_normal_only(capsule):
  m, _, stock, _ = capsule
  for name, capsule_quat, plane_quat, near_normal in CASES:
    d, dx = _c_contacts(m, capsule_quat, plane_quat)
    error = np.abs(np.asarray(stock(dx)[2]) - d.contact.frame.reshape(2, 3, 3)).max()
    if near_normal:
      assert error > 0.1, name  # tangents rotated about the normal (or not orthogonal to it)
    elif near_normal is False:
      assert error < 1e-12, name


def test_stock_mjx_gives_an_exactly_vertical_capsule_tangent_y_where_c_gives_x(capsule):
  m, _, stock, fixed = capsule
  d, dx = _c_contacts(m, FLAT, FLAT)
  np.testing.assert_array_equal(d.contact.frame[0, 3:6], [1.0, 0.0, 0.0])
  np.testing.assert_array_equal(np.asarray(fixed(dx)[2])[0, 1], [1.0, 0.0, 0.0])
  np.testing.assert_array_equal(np.asarray(stock(dx)[2])[0, 1], [0.0, 1.0, 0.0])


@pytest.fixture
def restore_table():
  before = collision_driver._COLLISION_FUNC[KEY]
  yield
  collision_driver._COLLISION_FUNC[KEY] = before


def test_install_is_idempotent_and_can_restore_stock_mjx(restore_table):
  mjx_contact.use_c_mujoco_plane_capsule_frame()
  mjx_contact.use_c_mujoco_plane_capsule_frame()
  assert collision_driver._COLLISION_FUNC[KEY] is mjx_contact.plane_capsule
  assert mjx_contact.is_installed()
  mjx_contact.use_c_mujoco_plane_capsule_frame(enable=False)
  assert collision_driver._COLLISION_FUNC[KEY] is collision_primitive.plane_capsule
  assert not mjx_contact.is_installed()


def test_install_refuses_other_mjx_versions(monkeypatch, restore_table):
  monkeypatch.setattr(mjx_version.importlib.metadata, "version", lambda _: "3.18.0")
  with pytest.raises(RuntimeError, match="mujoco-mjx 3.18.0"):
    mjx_contact.use_c_mujoco_plane_capsule_frame()


def test_installed_collider_is_what_mjx_forward_uses(capsule, restore_table):
  m, mx, _, _ = capsule
  mjx_contact.use_c_mujoco_plane_capsule_frame()
  forward = jax.jit(lambda dx: mjx.forward(mx, dx))  # traced now, with the fix installed
  for capsule_quat in (FLAT, _tilt(np.radians(20), 250)):
    d, dx = _c_contacts(m, capsule_quat, FLAT)
    frame = np.asarray(forward(dx)._impl.contact.frame)
    np.testing.assert_allclose(frame, d.contact.frame.reshape(2, 3, 3), rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------------------
# Gymnasium's Ant


def _ant_model():
  root = importlib.util.find_spec("gymnasium").submodule_search_locations[0]
  return mujoco.MjModel.from_xml_path(os.path.join(root, "envs", "mujoco", "assets", "ant.xml"))


def _near_vertical_foot_contacts(m, d):
  """Active floor–capsule contacts whose capsule is within 30 degrees of the floor normal."""
  found = []
  for c in d.contact[: d.ncon] if d.ncon else []:
    cap = c.geom[1]
    if m.geom_type[c.geom[0]] == GeomType.PLANE and m.geom_type[cap] == GeomType.CAPSULE:
      axis = d.geom_xmat[cap].reshape(3, 3)[:, 2]
      if c.dist < c.includemargin and abs(axis[2]) > np.cos(np.radians(30)):
        found.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, cap))
  return found


@pytest.fixture(scope="module")
def ant():
  """One step from a state with a near-vertical foot on the floor: C, stock MJX and fixed MJX.

  The state: Ant's reset pose stepped by C MuJoCo with controls uniform in [-1, 1] (seed 0), at
  least 20 steps and until mj_forward reports such a contact (the ankles swing to their 70 degree
  limit, leaving the lower legs steep).
  """
  m = _ant_model()
  d = mujoco.MjData(m)
  rng = np.random.default_rng(0)
  for k in range(200):
    d.ctrl[:] = rng.uniform(-1.0, 1.0, m.nu)
    mujoco.mj_step(m, d)
    mujoco.mj_forward(m, d)  # contacts of the state the next step starts from
    feet = _near_vertical_foot_contacts(m, d)
    if k >= 20 and feet:
      break
  else:
    raise AssertionError("no near-vertical foot contact within 200 steps")
  d.ctrl[:] = rng.uniform(-1.0, 1.0, m.nu)
  mx = mjx.put_model(m, impl="jax")
  dx = mjx.put_data(m, d, impl="jax")

  before = collision_driver._COLLISION_FUNC[KEY]
  try:
    # Separate lambdas: JAX caches a trace per Python function, and the table is read when tracing.
    mjx_contact.use_c_mujoco_plane_capsule_frame(enable=False)
    stock = jax.jit(lambda a, b: mjx.step(a, b))(mx, dx)
    mjx_contact.use_c_mujoco_plane_capsule_frame()
    fixed = jax.jit(lambda a, b: mjx.step(a, b))(mx, dx)
  finally:
    collision_driver._COLLISION_FUNC[KEY] = before

  c = mujoco.MjData(m)
  c.qpos[:], c.qvel[:], c.ctrl[:], c.qacc_warmstart[:] = d.qpos, d.qvel, d.ctrl, d.qacc_warmstart
  c.time = d.time
  mujoco.mj_step(m, c)
  return dict(m=m, mx=mx, d=d, dx=dx, steps=k + 1, feet=feet, c=c, stock=stock, fixed=fixed)


def test_the_near_vertical_floor_contacts_of_the_chosen_state_are_ankles(ant):
  # (The fixture only returns a state that has such contacts; which geoms they are is checked here.)
  assert all(name.endswith("ankle_geom") for name in ant["feet"]), ant["feet"]


def test_ant_foot_contact_frames_of_fixed_collider_equal_c_mujoco(ant):
  m, mx, d, dx = ant["m"], ant["mx"], ant["d"], ant["dx"]
  n_checked = 0
  for i in range(d.ncon):
    g1, g2 = d.contact.geom[i]
    if m.geom_type[g1] != GeomType.PLANE or m.geom_type[g2] != GeomType.CAPSULE:
      continue
    _, pos, frame = (np.asarray(x) for x in mjx_contact.plane_capsule(
        mx, dx, None, jnp.array([[g1, g2]])))
    j = np.argmin(np.linalg.norm(pos - d.contact.pos[i], axis=1))  # C keeps only ends in margin
    np.testing.assert_allclose(pos[j], d.contact.pos[i], rtol=0, atol=1e-12)
    np.testing.assert_allclose(frame[j], d.contact.frame[i].reshape(3, 3), rtol=0, atol=1e-12)
    n_checked += 1
  assert n_checked >= len(ant["feet"])


def test_one_ant_mjx_step_with_the_fix_matches_c_mj_step(ant):
  c, fixed = ant["c"], ant["fixed"]
  np.testing.assert_allclose(np.asarray(fixed.qpos), c.qpos, rtol=0, atol=1e-9)
  np.testing.assert_allclose(np.asarray(fixed.qvel), c.qvel, rtol=0, atol=1e-9)


def test_one_ant_stock_mjx_step_does_not_match_c_mj_step(ant):
  c, stock = ant["c"], ant["stock"]
  assert np.abs(np.asarray(stock.qpos) - c.qpos).max() > 1e-5
  assert np.abs(np.asarray(stock.qvel) - c.qvel).max() > 1e-3
