"""The grasp-refinement episode for ONE env: ``reset(key, case)`` and ``step(state, action)`` (SPEC §3, §5, §6).

Every call of ``step`` simulates one policy period (1/3 s) for every env, whatever its stage, so a vmapped batch
does equal work per env. The reset is spread over the first steps of an episode: the hand approaches the
erroneous grasp pose, closes until contact (+0.1 rad per finger every 50 ms) and settles; during those steps the
action is ignored (``acting`` is False) and no transition is recorded. The policy then acts in REFINE, LIFT and HOLD.

Each period is 20 ticks of 1/60 s (the original's 60 Hz reward clock); a tick is ``substeps`` physics steps. The
reward is the mean of 14 samples over the last 70% of the period; the observation averages the contacts of the
last ~25 ms.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_grasp import _mjx_compat
from mjx_grasp import cases as cases_lib
from mjx_grasp import hand, metrics, rewards, sensing, stages
from mjx_grasp import model as model_lib
from mjx_grasp.config import Config
# The hand's poses, also reached as env.X.
from mjx_grasp.poses import (euler_sxyz, grasp_shell_pose, hand_ctrl, matrix_rpy, mujoco_c_grasp, rot_x,  # noqa: F401
                             rot_y, rot_z, transform, translation, wrist_targets)
from mjx_grasp.schedule import APPROACH_DISTANCE, Schedule
from mjx_grasp.types import END_REASONS, OBJECT_TYPES, SENSING_FRAMEWORKS, Contacts, GraspCase, ObjectType, Stage


def without_sensors(mx: mjx.Model) -> mjx.Model:
  """``mx`` with MuJoCo's sensor stage disabled (``mjDSBL_SENSOR``): a step computes no sensor (MJX-JAX leaves
  ``sensordata`` as it was, MuJoCo Warp zeroes it) and moves the bodies exactly as ``mx`` does (no sensor feeds back
  into the dynamics)."""
  return mx.tree_replace({"opt.disableflags": mx.opt.disableflags | mjx.DisableBit.SENSOR})


#: Name scopes of the step's parts (they label its device time in profiles, ``benchmarks/profile_sweep.py``).
SCOPE_PHYSICS = "env.physics"
SCOPE_SENSING = "env.sensing"
SCOPE_METRICS = "env.metrics"
SCOPE_RETRY = "env.retry_reset"


@struct.dataclass
class EnvParams:
  """Per-model data that may differ inside one vmapped batch (configurations sharing shapes)."""

  reward: rewards.RewardWeights  # the reward framework as weights (rewards.reward_weights)
  # () int32 index into SENSING_FRAMEWORKS; it selects the observation only in a padded layout
  # (``env.sensing.layout_frameworks``), where it must be one of the layout's frameworks.
  sensing_framework: jax.Array


@struct.dataclass
class EnvState:
  """State of one env. Shapes are for one env; a batch adds leading axes.

  Attributes:
    data: MJX physics data.
    case: the episode's GraspCase (its wrist error may have been regenerated after a knock-over).
    key: () PRNG key of the episode (wrist-error regeneration, sensor noise).
    stage: () int32 Stage.
    stage_step: () int32 policy steps completed in the current policy stage.
    phase_tick: () int32 ticks spent in the current reset phase (APPROACH, CLOSE, SETTLE).
    step_count: () int32 policy steps taken in this episode.
    wrist_pose: (4, 4) commanded shell pose without the lift offset (policy increments right-multiply it).
    approach_pose: (4, 4) shell pose the approach starts from.
    lift_z: () float, scripted lift offset in world z so far.
    motor: (3,) finger motor commands, rad.
    touched: (3,) bool, fingers that touched the object while closing.
    obj_start: (3,) object position when refinement began.
    obj_rest: (7,) object pose (pos, quat) at reset, for the knock-over check.
    retries: () int32 knocked-over wrist-error regenerations in this episode.
    obs: (obs_size,) observation in [0, 1].
    reward: () reward of the last step.
    reward_terms: (7,) mean over the last step's samples of rewards.TERM_NAMES.
    episode_return: () sum of rewards of the episode.
    episode_terms: (7,) sums of ``reward_terms`` over the episode's policy steps (per-episode logging).
    acting: () bool, the next step consumes the policy's action.
    done: () bool, the episode ended with the last step.
    nonfinite: () bool, the physics state became non-finite, or cannot be trusted because MuJoCo Warp's buffers
      overflowed (``overflow``); the episode ends and is not scored.
    overflow: () bool, MuJoCo Warp dropped contacts or constraint rows of this env in the episode's last step
      (``sim.warp_contacts_per_world``, ``sim.warp_constraints_per_world`` or the scene's ``worlds`` too small).
    invalid: () bool, the object was knocked over on every retry (the episode ends, it is not scored).
    lift_success, hold_success: () bool.
    object_type: () int32, copy of case.object_type for logging.
    end_reason: () int32 index into END_REASONS: why the episode ended ("unfinished" while it runs).
    hold_start: (3,) object position in the shell (palm) frame when the hold began.
    hold_slip: () m, the object's displacement in the shell frame from the hold's start to its last step (NaN
      before a hold): the in-hand slip.
  """

  data: mjx.Data
  case: GraspCase
  key: jax.Array
  stage: jax.Array
  stage_step: jax.Array
  phase_tick: jax.Array
  step_count: jax.Array
  wrist_pose: jax.Array
  approach_pose: jax.Array
  lift_z: jax.Array
  motor: jax.Array
  touched: jax.Array
  obj_start: jax.Array
  obj_rest: jax.Array
  retries: jax.Array
  obs: jax.Array
  reward: jax.Array
  reward_terms: jax.Array
  episode_return: jax.Array
  episode_terms: jax.Array
  acting: jax.Array
  done: jax.Array
  nonfinite: jax.Array
  invalid: jax.Array
  lift_success: jax.Array
  hold_success: jax.Array
  object_type: jax.Array
  overflow: jax.Array
  end_reason: jax.Array
  hold_start: jax.Array
  hold_slip: jax.Array


@struct.dataclass
class TickCarry:
  """What one tick of a period hands the next (``GraspEnv.step``'s scan carry): the physics, the reset phases' and the
  scripted lift's progress and the observation window. Fields as in :class:`EnvState`; ``ready``: the settle ended
  in this period; ``window``: the contact sums of the observation window (``sensing.empty_window``)."""

  data: mjx.Data
  case: GraspCase
  stage: jax.Array
  phase_tick: jax.Array
  approach_pose: jax.Array
  wrist_pose: jax.Array
  motor: jax.Array
  lift_z: jax.Array
  touched: jax.Array
  ready: jax.Array
  window: Contacts


@struct.dataclass
class TickRecord:
  """One tick's end, as the reward samples read it: the pads' contacts, the object's centre (3,) and the stage the
  tick ran in. ``GraspEnv.step(..., ticks=True)`` returns every tick's, stacked on a leading axis, with ``qpos`` and
  ``wrist_ctrl`` (the wrist actuators' commands) set; inside ``step`` they are None."""

  contacts: Contacts
  center: jax.Array
  stage: jax.Array
  qpos: jax.Array | None = None
  wrist_ctrl: jax.Array | None = None


@struct.dataclass
class PhysicsReset:
  """A fresh physics state for a case: the data with the hand backed off, the grasp and approach poses, the object's
  rest pose (7,) and the retry count."""

  data: mjx.Data
  wrist_pose: jax.Array
  approach_pose: jax.Array
  obj_rest: jax.Array
  retries: jax.Array


@struct.dataclass
class ResetEnd:
  """How a period ends a reset (``GraspEnv._end_of_reset``): start refining, retry (``case`` with its new wrist error
  and its fresh physics ``reset``) or give up; all False while no reset ends."""

  start_refine: jax.Array
  retry: jax.Array
  give_up: jax.Array
  case: GraspCase
  reset: PhysicsReset


# ---------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GraspEnv:
  """The grasp-refinement env of one configuration's shapes. Functions are for one env; vmap outside.

  Attributes:
    cfg: the configuration (static: shapes, gains, weights, schedule).
    scene: model, MJX model and name indices.
  """

  cfg: Config
  scene: model_lib.Scene
  uses_params: bool = True

  @classmethod
  def create(cls, cfg: Config, object_type: str | None = None, worlds: int | None = None) -> "GraspEnv":
    """The env of ``cfg``.

    Args:
      cfg: the configuration.
      object_type: None for an env of every object type (the training sampler draws the type per episode). An
        object type gives an env of that type alone: its scene has no colliders for the other shapes
        (``model.build``), so each physics step costs less, and ``reset_training`` draws cases of that type only.
        ``reset`` must then be given cases of that type (the motion of any other would be wrong: its shape would
        pass through the hand).
      worlds: MuJoCo Warp only (``sim.impl``): the envs, over all models, that one batched call steps; it sizes the
        shared contact buffer (``model.build``). Ignored by MJX-JAX.
    """
    Schedule.of(cfg)  # a timestep or period that is not whole ticks is refused before the scene is built
    return cls(cfg=cfg, scene=model_lib.build(cfg.sim, object_type=object_type, worlds=worlds))

  @property
  def object_type(self) -> str | None:
    """The one object type this env simulates, or None for all of them."""
    return self.scene.object_type

  # -- sizes -----------------------------------------------------------------------------------------------------
  @property
  def channels(self) -> sensing.Channels:
    return sensing.channels(self.cfg.env.sensing)

  @property
  def layout(self) -> sensing.Layout | None:
    """The padded observation layout of ``env.sensing.layout_frameworks``, or None (``channels`` alone)."""
    return sensing.layout(self.cfg.env.sensing)

  @property
  def observation_size(self) -> int:
    layout = self.layout
    return self.channels.obs_size if layout is None else layout.obs_size

  @property
  def observation_maps(self) -> tuple[np.ndarray, ...] | None:
    """In a padded layout, for each of its frameworks the positions of that framework's unpadded observation in the
    padded one (``sensing.Layout.index_map``); None otherwise. ``train.make_train`` initializes a model's networks
    as those of its unpadded observation from them."""
    layout = self.layout
    return None if layout is None else tuple(layout.index_map(f) for f in layout.frameworks)

  def observation_variant(self, params: EnvParams | None) -> jax.Array:
    """() int32: which of ``observation_maps`` the model of ``params`` (None: the defaults) observes (traced)."""
    params = self.default_params() if params is None else params
    return self.layout.variant(params.sensing_framework)

  @property
  def action_size(self) -> int:
    return 9

  @property
  def substeps(self) -> int:
    return self.schedule.substeps

  @functools.cached_property
  def schedule(self) -> Schedule:
    """The tick and step counts of ``cfg`` (static; computed once per env)."""
    return Schedule.of(self.cfg)

  @property
  def sensor_substeps(self) -> str:
    """``sim.sensor_substeps`` resolved for this scene's implementation: "all" or "read"."""
    mode = self.cfg.sim.sensor_substeps
    if mode == "auto":
      return "read" if self.scene.impl == "warp" else "all"
    return mode

  def default_params(self) -> EnvParams:
    return self.make_params()

  def make_params(self, reward: str | None = None, sensing_framework: str | None = None) -> EnvParams:
    """EnvParams of one model: a reward and a sensing framework by name (default: the config's).

    Raises:
      ValueError: an unknown reward framework, or a sensing framework that the observation cannot hold (outside
        ``env.sensing.layout_frameworks``, or other than ``env.sensing.framework`` when that is empty).
    """
    s_cfg = self.cfg.env.sensing
    sensing_framework = s_cfg.framework if sensing_framework is None else sensing_framework
    sensing.check_observable(s_cfg, sensing_framework)
    return EnvParams(
        reward=rewards.reward_weights(reward or self.cfg.env.reward.framework, self.cfg.env.reward),
        sensing_framework=jnp.int32(SENSING_FRAMEWORKS.index(sensing_framework)))

  # -- physics helpers -------------------------------------------------------------------------------------------
  def _ctrl(self, pose: jax.Array, motor: jax.Array) -> jax.Array:
    return hand_ctrl(self.scene.index, self.scene.mj_model.nu, pose, motor)

  def _initial_data(self, mx: mjx.Model, case: GraspCase, pose: jax.Array) -> mjx.Data:
    idx = self.scene.index
    # Warp data comes from the scene's template: its buffers are sized for the batch, and Warp makes data only
    # from a MuJoCo C model (outside any trace).
    d = mjx.make_data(mx) if self.scene.warp_data is None else self.scene.warp_data
    qpos = d.qpos
    # Wrist joints: x, y, z, then yaw, pitch, roll (chain order); R = Rz(yaw) Ry(pitch) Rx(roll).
    qpos = qpos.at[idx.wrist_qpos].set(jnp.concatenate([pose[:3, 3], matrix_rpy(pose[:3, :3])[::-1]]))
    z = model_lib.object_rest_height(case.object_type, case.size)
    obj = jnp.array([hand.OBJECT_XY[0], hand.OBJECT_XY[1], 0.0, 1.0, 0.0, 0.0, 0.0]).at[2].set(z)
    qpos = qpos.at[idx.object_qpos:idx.object_qpos + 7].set(obj)
    # No mjx.forward: the first mjx.step of the episode computes every derived quantity from these inputs (qpos,
    # qvel, ctrl, warm start), and nothing reads a derived one before it, so the episode is the one a forwarded
    # state gives (tests/test_env.py checks it bit for bit), without a forward pass per reset slot and retry.
    d = model_lib.place_world_geoms(self.scene, mx, d)
    return d.replace(qpos=qpos, ctrl=self._ctrl(pose, jnp.zeros(3)))

  def _physics_reset(self, key: jax.Array, case: GraspCase, retries: jax.Array) -> PhysicsReset:
    mx = model_lib.apply_case(self.scene, case)
    final = grasp_shell_pose(case)
    # Back off along the shell's approach axis (+z points at the object).
    start = final @ translation(jnp.array([0.0, 0.0, -APPROACH_DISTANCE]))
    d = self._initial_data(mx, case, start)
    return PhysicsReset(data=d, wrist_pose=final, approach_pose=start,
                        obj_rest=d.qpos[self.scene.index.object_qpos:][:7], retries=retries)

  def reset(self, key: jax.Array, case: GraspCase, params: EnvParams | None = None) -> EnvState:
    """Start an episode for ``case`` (the reset's approach, closing and settling run in the next steps)."""
    key, sub = jax.random.split(key)
    phys = self._physics_reset(sub, case, jnp.int32(0))
    f = jnp.float32
    return EnvState(
        case=case, key=key, stage=jnp.int32(Stage.APPROACH), stage_step=jnp.int32(0), phase_tick=jnp.int32(0),
        step_count=jnp.int32(0), lift_z=f(0.0), motor=jnp.zeros(3), touched=jnp.zeros(3, bool),
        obj_start=phys.obj_rest[:3], obs=jnp.zeros(self.observation_size), reward=f(0.0),
        reward_terms=jnp.zeros(len(rewards.TERM_NAMES)), episode_return=f(0.0),
        episode_terms=jnp.zeros(len(rewards.TERM_NAMES)), acting=jnp.bool_(False),
        done=jnp.bool_(False), nonfinite=jnp.bool_(False), invalid=jnp.bool_(False),
        lift_success=jnp.bool_(False), hold_success=jnp.bool_(False), object_type=case.object_type,
        overflow=jnp.bool_(False), end_reason=jnp.int32(0), hold_start=jnp.zeros(3), hold_slip=f(jnp.nan),
        data=phys.data, wrist_pose=phys.wrist_pose, approach_pose=phys.approach_pose, obj_rest=phys.obj_rest,
        retries=phys.retries)

  def reset_training(self, key: jax.Array, params: EnvParams | None = None) -> EnvState:
    """Reset with a fresh training case drawn from ``key``."""
    k1, k2 = jax.random.split(key)
    t = None if self.object_type is None else OBJECT_TYPES.index(self.object_type)
    return self.reset(k2, cases_lib.sample_training_case(k1, object_type=t), params)

  # -- sensing ----------------------------------------------------------------------------------------------------
  def contacts(self, d: mjx.Data) -> Contacts:
    idx = self.scene.index
    return sensing.pad_contacts(d.sensordata, idx.pad_sensor_adr, idx.sensor_slots, d.xmat[idx.pad_frame_bodies])

  def on_support(self, d: mjx.Data) -> jax.Array:
    """The object touches the ground or the mount."""
    return jnp.any(d.sensordata[self.scene.index.support_found_adr] > 0)

  def object_center(self, d: mjx.Data) -> jax.Array:
    """(3,) position of the object body (its centre of mass)."""
    return d.xpos[self.scene.index.object_body]

  def quality(self, c: Contacts, center: jax.Array, case: GraspCase) -> metrics.GraspQuality:
    """Grasp metrics of contacts ``c`` on ``case``'s object with its centre at ``center`` (3,)."""
    r = self.cfg.env.reward
    return metrics.grasp_quality(c.pos, c.normal, c.force, c.active, center, metrics.gravity_wrench(case.mass),
                                 mu=r.mu, num_edges=r.num_edges)

  def reward_samples(self, samples: TickRecord, case: GraspCase, params: EnvParams) -> jax.Array:
    """(T, len(TERM_NAMES)) reward terms of T samples taken in one period, computed together (the reward itself is
    the last term).

    Args:
      samples: the ticks' records (:class:`TickRecord`, leading (T,) axis).
      case: the episode's case.
      params: the model's EnvParams.
    """
    def one(sample):
      q = self.quality(sample.contacts, sample.center, case)
      _, terms = rewards.sample_reward(params.reward, q.epsilon_f, q.epsilon_tau, q.delta_cur,
                                       q.delta_task, sample.stage == Stage.REFINE, self.cfg.env.reward)
      return terms

    with jax.named_scope(SCOPE_METRICS):
      return jax.vmap(one)(samples)

  @property
  def _unroll_substeps(self) -> bool:
    return self.cfg.sim.unroll in ("substeps", "period")

  # -- step -------------------------------------------------------------------------------------------------------
  def _tick(self, mx: mjx.Model, mx_quiet: mjx.Model | None, st: TickCarry, tick_index: jax.Array, record: bool
            ) -> tuple[TickCarry, TickRecord]:
    """One 1/60 s tick: reset-phase logic, controls, substeps and the obs window; returns the new carry and the
    tick's :class:`TickRecord` (what a reward sample at its end needs; with ``record`` also qpos and wrist controls).

    ``mx_quiet``: None, or ``mx`` with MuJoCo's sensor stage disabled, which then steps every substep but the last
    (a tick before the observation window: nothing reads their sensors)."""
    stage = st.stage
    ecfg = self.cfg.env
    in_approach = stage == Stage.APPROACH
    in_close = stage == Stage.CLOSE
    in_settle = stage == Stage.SETTLE
    sch = self.schedule
    alpha = jnp.clip((st.phase_tick + 1) / sch.approach_ticks, 0.0, 1.0)
    start, final = st.approach_pose, st.wrist_pose
    approach_pose = final.at[:3, 3].set(start[:3, 3] + alpha * (final[:3, 3] - start[:3, 3]))
    close_now = in_close & (st.phase_tick % sch.close_period_ticks == 0)  # 3 ticks: 20 Hz
    motor = jnp.where(close_now & ~st.touched, st.motor + ecfg.close_increment, st.motor)
    motor = jnp.clip(motor, 0.0, hand.MOTOR_MAX)
    lift_z = jnp.where(stage == Stage.LIFT, jnp.minimum(st.lift_z + sch.lift_rate, ecfg.lift_height), st.lift_z)
    pose = jnp.where(in_approach, approach_pose, final)
    pose = translation(jnp.array([0.0, 0.0, 1.0]) * lift_z) @ pose
    d = st.data.replace(ctrl=self._ctrl(pose, motor))
    first_obs_substep = sch.first_obs_substep

    c_physics = self.scene.c_physics

    def substep(c, k, m=mx, read=True):
      d, acc = c
      with jax.named_scope(SCOPE_PHYSICS):
        d = mjx.step(m, d) if c_physics is None else c_physics.step(st.case, d)
      if not read:
        return (d, acc), None
      with jax.named_scope(SCOPE_SENSING):
        w = (tick_index * self.substeps + k >= first_obs_substep).astype(jnp.float32)
        return (d, sensing.accumulate(acc, self.contacts(d), w)), None

    if mx_quiet is None:
      (d, acc), _ = jax.lax.scan(substep, (d, st.window), jnp.arange(self.substeps), unroll=self._unroll_substeps)
    else:
      (d, acc), _ = jax.lax.scan(lambda c, k: substep(c, k, mx_quiet, False), (d, st.window),
                                 jnp.arange(self.substeps - 1), unroll=self._unroll_substeps)
      (d, acc), _ = substep((d, acc), self.substeps - 1)
    c = self.contacts(d)
    finger_touch = jnp.stack([c.active[1] | c.active[2], c.active[3] | c.active[4], c.active[5] | c.active[6]])
    touched = st.touched | (in_close & finger_touch)
    # OI §3.1 step 6: stop once every finger touched (or touched / is past 3.5 rad), or after 6 s.
    tick_next = st.phase_tick + 1
    approach_done = in_approach & (tick_next >= sch.approach_ticks)
    close_done = in_close & (jnp.all(touched | (motor >= 3.5)) | (tick_next >= sch.close_timeout_ticks))
    settle_done = in_settle & (tick_next >= sch.settle_ticks)
    new_stage = jnp.select([approach_done, close_done], [Stage.CLOSE, Stage.SETTLE], stage)
    if ecfg.close_tighten:
      motor = jnp.where(close_done, jnp.clip(motor + ecfg.close_tighten, 0.0, hand.MOTOR_MAX), motor)
    # SETTLE stays until the period ends; the env then starts refining (or retries after a knock-over).
    phase_tick = jnp.where(new_stage != stage, 0, tick_next)
    # What a reward sample needs; the metrics of the sampled ticks are computed together after the period
    # (``reward_samples``), in one batch instead of one per tick.
    sample = TickRecord(contacts=c, center=self.object_center(d), stage=stage,
                        qpos=d.qpos if record else None,
                        wrist_ctrl=d.ctrl[self.scene.index.wrist_act] if record else None)
    return st.replace(data=d, window=acc, motor=motor, lift_z=lift_z, touched=touched,
                      stage=new_stage.astype(jnp.int32), phase_tick=phase_tick.astype(jnp.int32),
                      ready=st.ready | settle_done), sample

  def _apply_action(self, state: EnvState, action: jax.Array) -> TickCarry:
    """The period's first carry: ``action``'s wrist and finger increments applied (only when ``state.acting``)."""
    ecfg = self.cfg.env
    a = jnp.clip(action, -1.0, 1.0) * state.acting
    # Wrist increments in the shell frame about the shell origin (OI §4.2); fingers add to the commanded motor.
    delta = translation(a[:3] * ecfg.max_wrist_translation) @ transform(
        euler_sxyz(a[3:6] * np.deg2rad(ecfg.max_wrist_rotation_deg)), jnp.zeros(3))
    wrist_pose = state.wrist_pose @ delta
    motor = jnp.clip(state.motor + a[6:9] * np.deg2rad(ecfg.max_finger_increment_deg), 0.0, hand.MOTOR_MAX)
    return TickCarry(data=state.data, case=state.case, stage=state.stage, phase_tick=state.phase_tick,
                     approach_pose=state.approach_pose, wrist_pose=wrist_pose, motor=motor, lift_z=state.lift_z,
                     touched=state.touched, ready=jnp.bool_(False), window=sensing.empty_window())

  def _period(self, mx: mjx.Model, carry: TickCarry, record: bool) -> tuple[TickCarry, TickRecord]:
    """The period's ticks from ``carry``: the last carry and every tick's record (leading axis ticks_per_step)."""
    sch = self.schedule
    # Ticks [0, quiet_ticks) read their sensors at their last substep only; the later ones (the observation window)
    # at every substep. With sensor_substeps "all" every tick reads every substep.
    quiet_ticks = 0
    mx_quiet = None
    if self.sensor_substeps == "read" and self.substeps > 1:
      quiet_ticks = sch.quiet_ticks
      mx_quiet = without_sensors(mx)
    parts = []
    for lo, hi, quiet in ((0, quiet_ticks, mx_quiet), (quiet_ticks, sch.ticks_per_step, None)):
      if hi > lo:
        carry, part = jax.lax.scan(lambda c, i, q=quiet: self._tick(mx, q, c, i, record), carry,
                                   jnp.arange(lo, hi), unroll=self.cfg.sim.unroll == "period")
        parts.append(part)
    samples = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *parts) if len(parts) > 1 else parts[0]
    return carry, samples

  def _observe(self, carry: TickCarry, params: EnvParams, key: jax.Array) -> jax.Array:
    """The observation at the period's end: contacts averaged over the observation window, in the shell frame,
    with the joint features, per the model's sensing framework."""
    d, idx = carry.data, self.scene.index
    c_avg = sensing.window_mean(carry.window, self.schedule.obs_substeps)
    c_shell = sensing.to_shell_frame(c_avg, d.xpos[idx.shell_body], d.xmat[idx.shell_body])
    joints = sensing.joint_features(d.qpos[idx.finger_qpos], d.qpos[idx.preshape_qpos])
    if self.layout is None:
      return sensing.observation(self.channels, joints, c_shell, key)
    return self.layout.observation(params.sensing_framework, joints, c_shell, key)

  def _end_of_reset(self, state: EnvState, carry: TickCarry, policy_stage: jax.Array, key: jax.Array
                    ) -> ResetEnd:
    """The end of a reset in this period (the settle done): the knock-over check, then REFINE (or the lift, for a
    scripted run), a retry with a new wrist error of the same norms, or giving up."""
    ecfg, idx, d = self.cfg.env, self.scene.index, carry.data
    ready = carry.ready & ~policy_stage
    rest = state.obj_rest
    moved = jnp.linalg.norm(d.qpos[idx.object_qpos:idx.object_qpos + 3] - rest[:3])
    q_now = d.qpos[idx.object_qpos + 3:idx.object_qpos + 7]
    tilt = 2.0 * jnp.arccos(jnp.clip(jnp.abs(jnp.sum(q_now * rest[3:])), 0.0, 1.0))
    # A sphere that spins in its mount is not knocked over: for spheres only the shift counts (docs/fidelity.md).
    tilted = (tilt > np.deg2rad(ecfg.knock_rotation_deg)) & (state.case.object_type != ObjectType.SPHERE)
    knocked = ready & ((moved > ecfg.knock_shift) | tilted)
    give_up = knocked & (state.retries >= ecfg.knock_retries)
    retry = knocked & ~give_up
    err = state.case.wrist_error
    height = 2.0 * model_lib.object_half_height(state.case.object_type, state.case.size)
    new_err = cases_lib.sample_wrist_error_with_norms(key, jnp.linalg.norm(err[:3]), jnp.linalg.norm(err[3:]),
                                                      height=height)
    retry_case = state.case.replace(wrist_error=new_err.astype(err.dtype))
    case = jax.tree_util.tree_map(lambda a, b: jnp.where(retry, a, b), retry_case, state.case)
    with jax.named_scope(SCOPE_RETRY):
      re = self._physics_reset(key, retry_case, state.retries + 1)
    return ResetEnd(start_refine=ready & ~knocked, retry=retry, give_up=give_up, case=case, reset=re)

  def step(self, state: EnvState, action: jax.Array, params: EnvParams | None = None, *, ticks: bool = False
           ) -> EnvState | tuple[EnvState, TickRecord]:
    """Advance one policy period (1/3 s). ``action`` in [-1, 1]^9 is used only when ``state.acting``.

    With ``ticks`` (static) also returns the period's tick records (:class:`TickRecord` with qpos and wrist controls,
    leading axis ``schedule.ticks_per_step``), for recording an episode tick by tick; the state is the same."""
    params = self.default_params() if params is None else params
    ecfg = self.cfg.env
    mx = model_lib.apply_case(self.scene, state.case)
    carry, samples = self._period(mx, self._apply_action(state, action), ticks)
    # Reward samples: the ticks of the period's last window_fraction only.
    sample_terms = self.reward_samples(
        jax.tree_util.tree_map(lambda x: x[self.schedule.reward_free_ticks:], samples), state.case, params)
    d = carry.data
    idx = self.scene.index
    key, k_noise, k_retry = jax.random.split(state.key, 3)
    # Observation: contacts averaged over the last schedule.OBS_WINDOW seconds.
    obs = self._observe(carry, params, k_noise)

    # Reward: mean of the samples; beta's terminal bonus below.
    terms = jnp.mean(sample_terms, axis=0)
    reward = terms[-1]

    # Policy-stage bookkeeping.
    obj_pos = d.qpos[idx.object_qpos:idx.object_qpos + 3]
    fq = d.qpos[idx.finger_qpos]
    adv = stages.advance(state.stage, state.stage_step, ecfg,
                         moved_too_far=jnp.linalg.norm(obj_pos - state.obj_start) > ecfg.obj_shift_tol,
                         joint_limit_hit=jnp.any(fq[:, 0] >= ecfg.joint_limit), lifted=~self.on_support(d))
    policy_stage = state.acting
    stage = jnp.where(policy_stage, adv.stage, carry.stage)
    stage_step = jnp.where(policy_stage, adv.stage_step, state.stage_step)
    lift_success = state.lift_success | (policy_stage & adv.lift_success)
    hold_success = policy_stage & adv.hold_success
    done = policy_stage & adv.done
    reward = jnp.where(policy_stage, reward + rewards.terminal_bonus(params.reward, hold_success), 0.0)
    # In-hand slip: the object's position in the shell frame, from the step that starts the hold to the last one.
    shell_p, shell_r = d.xpos[idx.shell_body], d.xmat[idx.shell_body]
    in_palm = shell_r.T @ (self.object_center(d) - shell_p)
    hold_start, hold_slip = stages.track_hold_slip(policy_stage, state.stage, adv.stage, in_palm, state.hold_start,
                                                   state.hold_slip)

    # End of the reset: knock-over check, then REFINE or a new wrist error with the same norms.
    end = self._end_of_reset(state, carry, policy_stage, k_retry)
    retry, give_up, start_refine, case, re = end.retry, end.give_up, end.start_refine, end.case, end.reset
    # A scripted run (refine_steps = 0) goes straight to the lift.
    first_stage = Stage.REFINE if ecfg.refine_steps > 0 else Stage.LIFT
    stage = jnp.where(start_refine, first_stage, stage)
    stage = jnp.where(give_up, Stage.DONE, stage)
    stage_step = jnp.where(start_refine, 0, stage_step)

    # Warp's flags are sticky until a reset: any dropped contact in the period's physics steps shows here.
    overflow = _mjx_compat.buffer_overflow(d)
    nonfinite = ~(jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel)) & jnp.all(jnp.isfinite(obs)))
    nonfinite = nonfinite | overflow
    obs = jnp.where(jnp.isfinite(obs), obs, 0.0)
    data = _mjx_compat.where(retry, re.data, d)
    episode_over = done | give_up | nonfinite
    next_acting = ((stage == Stage.REFINE) | (stage == Stage.LIFT) | (stage == Stage.HOLD)) & ~episode_over
    reward = jnp.where(nonfinite, 0.0, reward)
    # Each condition ends the episode (episode_over); otherwise the reason stays ("unfinished" until the end).
    r = END_REASONS.index
    end_reason = jnp.select([overflow, nonfinite, give_up, done], [r("overflow"), r("nonfinite"), r("invalid"),
                                                                    adv.reason], state.end_reason)
    new_state = state.replace(
        data=data, case=case, key=key, stage=jnp.where(episode_over, Stage.DONE, stage).astype(jnp.int32),
        stage_step=stage_step.astype(jnp.int32),
        phase_tick=jnp.where(retry | start_refine, 0, carry.phase_tick).astype(jnp.int32),
        step_count=state.step_count + policy_stage.astype(jnp.int32),
        wrist_pose=jnp.where(retry, re.wrist_pose, carry.wrist_pose),
        approach_pose=jnp.where(retry, re.approach_pose, state.approach_pose),
        lift_z=carry.lift_z, motor=jnp.where(retry, 0.0, carry.motor),
        touched=jnp.where(retry, False, carry.touched),
        obj_start=jnp.where(start_refine, obj_pos, state.obj_start),
        obj_rest=jnp.where(retry, re.obj_rest, state.obj_rest), retries=jnp.where(retry, re.retries, state.retries),
        obs=obs, reward=reward, reward_terms=jnp.where(policy_stage, terms, 0.0),
        episode_return=state.episode_return + reward,
        episode_terms=state.episode_terms + jnp.where(policy_stage & ~nonfinite, terms, 0.0),
        acting=next_acting, done=episode_over,
        nonfinite=nonfinite, invalid=give_up, lift_success=lift_success & ~nonfinite,
        hold_success=hold_success & ~nonfinite, object_type=case.object_type, overflow=overflow,
        end_reason=end_reason.astype(jnp.int32),
        hold_start=hold_start, hold_slip=hold_slip)
    return (new_state, samples) if ticks else new_state
