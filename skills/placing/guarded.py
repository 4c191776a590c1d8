"""A hand-written placing controller for an uncertain cell: :class:`GuardedPlacer` (policy ``guarded``).

It is :class:`skills.placing.scripted.ScriptedPlacer` with three changes
(issue 12), for a cell whose table height, grasp and observations are off
(:mod:`skills.placing.uncertainty`):

- **guarded descent**: once aligned over the target, the block sinks at
  ``guard_speed`` from ``guard_height`` above its believed target to at most
  ``guard_depth`` below it, and the gripper lets go when the wrist says
  contact: the wrench's force against the approach (the z force for a
  straight descent; :data:`skills.placing.spaces.OBS_LAYOUT_WRENCH`) rises
  more than ``contact_force`` above its free-air value (a running mean taken
  during the carry, like zeroing the sensor before the place).
  The believed height never decides the release (it is off by the table's
  error), so the block is neither pushed into the structure nor dropped;
  at ``guard_depth`` without contact it is let go all the same;
- **release latch**: once the decision to let go is taken it stays taken
  for the episode (the scripted controller re-decides every step from the
  noisy pose and re-grasps a block it had begun to let go, shifted);
- **gains for one step of latency**: with an action executed one control
  step late, a proportional gain ``k`` settles without ringing for
  ``k * DT <= 0.25``; the defaults are ``gain`` 4 /s and ``rot_gain`` 3 /s
  (the script's 8 and 6 give ``k * DT`` 0.4 and 0.3).  In a cell without
  latency (the exact simulation, ``none``) :meth:`GuardedPlacer.for_config`
  and :class:`skills.place.PlaceSkill` use the script's 8 and 6
  (:func:`guarded_gains`): at 4 /s an SL block closing in on the walls of the
  SL block below, in ``sl_tower`` under ``none``, pushed that block 1.0-1.4 mm.

It needs the wrench in its observation: build the env with
``wrench_obs=True`` (``python -m skills.evaluate_place --policy guarded``
does).  It keeps state (the latch, the free-air force), reset by
:meth:`reset` and whenever an observation's time is 0 (a new episode).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from skills.placing.config import PlaceEnvConfig
from skills.placing.scripted import LIMIT_RELEASE_STEPS, ScriptedPlacer
from skills.placing.spaces import PlaceObs, layout_for
from skills.placing.task import DT, MAX_STEPS
from skills.placing.uncertainty import Uncertainty

NO_SAY, RELEASE_NOW, VETO_RELEASE = 0, -1, 1
"""What a residual policy says on letting go (:meth:`GuardedPlacer.act`): nothing, now, not now."""


CONTACT_FORCE = 2.0
"""The rise (N) of the wrist's force against the approach over its free-air value that means contact."""
LEAN_CONTACT_FORCE = 3.0
"""That rise for a block that will stand by leaning on a neighbour's face (the hooked SL block of a
column; ``leans`` in :func:`skills.placing.structure.options_among`).  With 1 N of noise a single
reading passes 2 N above the free-air value by chance in about one control step of forty, and such a
block let go a few millimetres above its seat tips as it lands: on 200 validation episodes of the
hooked SL target under ``cell`` (``guarded`` + estimator) 3 N placed 89 % against 82.5 % at 2 N, and
under ``none`` 100 % against 98 %; on the resting SL targets 3 N placed as often but with a 20 %
larger error, so they keep 2 N (``benchmarks/place_guarded_options.py``)."""

BRAKE_MARGIN = 0.004
"""How far (m) above ``guard_height`` the block brakes to the guarded speed by default (``near_height``).
A task's faster ``near_speed`` (the structure-aware options give a block among neighbours 50 mm/s) wins
over it unless ``brake_height`` is given: with ``brake_height=guard_height + BRAKE_MARGIN`` the hooked SL
block under ``cell`` no longer hits its seat at 40-50 mm/s and over 30 N (1,000 held-out episodes:
83.9 % against 82.5 %, n.s.; mean error 16 % lower), but builds under ``cell`` went from 16, 14 and 14
to 15, 11 and at most 13 of 16 (estimator, raw readings, ``td3``), so it is off by default."""

GUARD_LATERAL = 0.02
"""How near (m) its target across the approach the block must be for its guarded descent to count: the
wrist's contact, the depth limit and (slid in sideways) the believed position let go only there.  A block
slid in sideways starts above its target and level with it along the approach; before this, one reading
of 3 N of noise along the approach let go of ``mixed_plinth``'s side-placed brick 0.19 m up (seed 1, raw
readings, under ``cell``), and it landed 30 mm off.  Far wider than any alignment the descent allows."""

LATENCY_GAINS = {"gain": 4.0, "rot_gain": 3.0}
"""The guarded controller's gains (1/s) for a cell with actuation latency (``cell``: one control step)."""
NO_LATENCY_GAINS = {"gain": 8.0, "rot_gain": 6.0}
"""Its gains without latency: the scripted controller's."""


def guarded_gains(latency_steps: int) -> dict[str, float]:
    """The guarded controller's gains for a cell whose actions run ``latency_steps`` control steps late."""
    return dict(LATENCY_GAINS if latency_steps > 0 else NO_LATENCY_GAINS)


class GuardedPlacer(ScriptedPlacer):
    """Guarded descent, release latch, latency-tuned gains; see the module docstring.

    Options beyond :class:`ScriptedPlacer`'s (whose defaults change to
    ``gain=4``, ``rot_gain=3``): ``guard_height`` (m) above the believed
    target where the guarded descent starts, ``guard_depth`` (m) how far
    below the believed target it goes at most, ``guard_speed`` (m/s) its
    sinking speed, ``contact_force`` (N) the rise of the wrist's force against
    the approach (its z force going straight down) over its free-air value
    that means contact (default :data:`CONTACT_FORCE`, for a block that ``leans``
    :data:`LEAN_CONTACT_FORCE`), ``contact_steps`` how many
    consecutive control steps must show it, ``baseline_rate`` (0..1) the
    weight of a new reading in the free-air running mean, ``guard_lateral`` (m) how near its target
    across the approach the block must be for the guarded descent to count (default
    :data:`GUARD_LATERAL`; ``contact_force`` 2 N: on 100
    training episodes under ``cell`` it placed as often as 3 N, rect 99 % and SL 97 %, and pushed
    the block below less, SL p95 0.82 mm instead of 1.14 mm; in a build of ``sl_tower`` under
    ``cell`` 3 N had moved placed blocks up to 2.8 mm).  ``near_height``
    defaults to ``guard_height`` + 4 mm (:data:`BRAKE_MARGIN`) and ``near_speed`` to
    ``guard_speed``: the block brakes to the guarded speed before it can
    touch (the table may be 3 mm higher than believed); ``brake_height`` (default off) makes a
    task's faster ``near_speed`` brake there too (see :data:`BRAKE_MARGIN`).
    ``release_lift`` (m; 0: off) and ``lift_speed`` (m/s): once the wrist has
    felt contact, the block is first backed off along the approach (lifted,
    going straight down) this far, still held, and only then let go (see
    :meth:`_lift_steps`): pressed onto its seat, a block is shoved sideways by
    the opening fingers; let go just clear of it, it drops and settles.
    """

    def __init__(
        self,
        *,
        gain: float = 4.0,
        rot_gain: float = 3.0,
        guard_height: float = 0.006,
        guard_depth: float = 0.005,
        guard_speed: float = 0.012,
        contact_force: float | None = None,
        contact_steps: int = 1,
        baseline_rate: float = 0.3,
        guard_lateral: float = GUARD_LATERAL,
        release_lift: float = 0.0,
        lift_speed: float = 0.02,
        **options: Any,
    ) -> None:
        options.setdefault("near_height", guard_height + BRAKE_MARGIN)
        options.setdefault("near_speed", guard_speed)
        super().__init__(
            gain=gain,
            rot_gain=rot_gain,
            press=guard_depth,
            landing_height=guard_height,
            landing_speed=guard_speed,
            **options,
        )
        if contact_force is None:
            contact_force = LEAN_CONTACT_FORCE if self.leans else CONTACT_FORCE
        if not (guard_height > 0 and guard_depth > 0 and guard_speed > 0 and contact_force > 0 and guard_lateral > 0):
            raise ValueError("guard_height, guard_depth, guard_speed, contact_force and guard_lateral must be positive")
        self.guard_lateral = guard_lateral
        self.guard_height = guard_height
        self.guard_depth = guard_depth
        self.guard_speed = guard_speed
        self.contact_force = contact_force
        self.contact_steps = int(contact_steps)
        self.baseline_rate = baseline_rate
        if not (release_lift >= 0 and lift_speed > 0):
            raise ValueError("release_lift must be >= 0 and lift_speed > 0")
        self.release_lift = release_lift
        self.lift_speed = lift_speed
        self._continues = False
        self.reset()

    @classmethod
    def for_config(cls, config: PlaceEnvConfig, **options: Any) -> GuardedPlacer:
        """A placer matching an env's options; the env must have ``wrench_obs=True``.

        Its gains follow the latency of the env's ``uncertainty`` (:func:`guarded_gains`) unless
        ``gain``/``rot_gain`` are given; its ``release_lift`` is the env's ``residual_lift`` where that is set
        (the residual policy then decides per placement whether the block is backed off)."""
        if not config.wrench_obs:
            raise ValueError("the guarded placer reads the wrist wrench: make the env with wrench_obs=True")
        for key, value in guarded_gains(Uncertainty.parse(config.uncertainty).latency_steps).items():
            options.setdefault(key, value)
        if config.residual_lift > 0:
            options.setdefault("release_lift", config.residual_lift)
        return super().for_config(config, **options)  # type: ignore[return-value]

    def reset(self) -> None:
        """Forget the episode: release latch off (on where :meth:`continue_release` asked), no free-air force
        yet."""
        self._latched, self._continues = self._continues, False
        self._baseline: float | None = None
        self._over = 0
        self._say = NO_SAY
        self._lift_say: bool | None = None
        self._lift_left = 0

    def continue_release(self) -> None:
        """Start the next episode with the decision to let go already taken: a build's next episode of the
        same placement, after the last one ended while its controller was letting go (the fingers opening,
        the block not yet clear of them).  Without it the next episode would re-decide from the wrist and
        close the fingers on the block again."""
        self._continues = True

    @property
    def latched(self) -> bool:
        """Whether it has decided to let go of the block this episode (the decision stays taken)."""
        return self._latched

    def act(self, obs: np.ndarray, *, release: int = NO_SAY, lift: bool | None = None) -> np.ndarray:
        """Like calling it, with a say on letting go (a residual policy's, :class:`PlaceBlockEnv`'s
        ``residual_release``): :data:`RELEASE_NOW` latches the release at once if the block is
        in its guarded descent (within ``guard_height`` of its believed target; ignored before),
        :data:`VETO_RELEASE` keeps the block this step whatever the wrist says (not at the time
        limit of a last episode), :data:`NO_SAY` leaves it to the controller.  ``lift`` (with
        ``release_lift`` > 0): whether a block let go on felt contact this step is first backed off
        (None: it is, as without a say)."""
        if release not in (NO_SAY, RELEASE_NOW, VETO_RELEASE):
            raise ValueError(f"release must be NO_SAY, RELEASE_NOW or VETO_RELEASE, got {release!r}")
        self._say = release
        self._lift_say = lift
        try:
            return self(obs)
        finally:
            self._say = NO_SAY
            self._lift_say = None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action for one observation (90 entries: with the wrench); stateful, so no batches."""
        o = np.asarray(obs)
        if o.ndim != 1:
            raise ValueError("GuardedPlacer keeps per-episode state: give one observation at a time")
        layout = layout_for(o.shape[0])
        if not layout.wrench:
            raise ValueError("GuardedPlacer needs the wrench in the observation (env option wrench_obs=True)")
        return self._act(layout.decode(o))

    def _act(self, o: PlaceObs) -> np.ndarray:
        if o.time <= 0.0:
            self.reset()
        assert o.wrench is not None
        # The force against the motion: along -approach (straight down: the z force; a block slid in
        # sideways feels the face it is slid against).
        fz = -float(o.wrench[:3] @ self.approach)
        T_held, T_goal = o.pose("held"), o.pose("held_target")
        e_p = T_goal[:3, 3] - T_held[:3, 3]
        s = float(e_p @ self.approach)  # still to go along the approach (believed)
        across = float(np.linalg.norm(e_p - s * self.approach))
        opening = (1.0 - o.gripper_closure) * self.stroke
        if not self._latched:
            # In the guarded descent: near the target along the approach, and across it too (a block
            # that slides in sideways starts above its target, level with it along the approach).
            guarding = s < self.guard_height and across < self.guard_lateral
            if not guarding or self._baseline is None:
                b = self._baseline
                self._baseline = fz if b is None else (1.0 - self.baseline_rate) * b + self.baseline_rate * fz
                self._over = 0
            else:
                self._over = self._over + 1 if fz - self._baseline > self.contact_force else 0
            # Slid in sideways, the block meets a neighbour's face that gives way below the contact
            # force (a brick slides at about 2 N): there the believed position lets go too.
            sideways = abs(float(self.approach[2])) < 0.999
            at_limit = self._at_time_limit(o.time)
            wants = self._over >= self.contact_steps or (
                guarding and (sideways and s <= 0.0 or s < -self.guard_depth + 1e-4)
            )
            if self._say == VETO_RELEASE:
                wants = False
            if wants or at_limit or (self._say == RELEASE_NOW and guarding):
                self._latched = True
                felt = self._over >= self.contact_steps and not at_limit and self._lift_say is not False
                self._lift_left = self._lift_steps(o.time) if felt else 0
        if not self._latched:
            return super()._act(o)
        if self._lift_left > 0:
            # Felt contact: back off along the approach, still holding the block, then let go.
            self._lift_left -= 1
            return self._to_action(o, -self.lift_speed * self.approach, np.zeros(3), 1.0)
        # Released (latched): hold still while the fingers open, then leave straight up.
        v = np.zeros(3)
        if opening > self.width + self._released:
            slow = float(o.tcp_pos[2] - T_held[2, 3]) < self.retreat_clear
            v[2] = self.slow_retreat_speed if slow else self.retreat_speed
        return self._to_action(o, v, np.zeros(3), self._release_closure)

    def _lift_steps(self, time: float) -> int:
        """Control steps of the back-off before letting go: ``release_lift`` at ``lift_speed`` (at least one
        step when on), none where fewer than :data:`~skills.placing.scripted.LIMIT_RELEASE_STEPS` steps of
        the episode are left (the release and the retreat need them)."""
        if self.release_lift <= 0.0 or time >= 1.0 - LIMIT_RELEASE_STEPS / MAX_STEPS:
            return 0
        return max(1, round(self.release_lift / (self.lift_speed * DT)))

    def _placed(self, e_p: np.ndarray, e_r: np.ndarray) -> bool:
        # The believed pose never lets go (the wrist or the depth limit does; see _act).
        return False
