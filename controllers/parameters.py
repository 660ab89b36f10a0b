"""Parameters of the hybrid controller, their validation and a derivation helper.

The paper ties its thresholds together (Section IV):

* ``0 < rho' < rho`` and ``0 < eps^e < eps^e'`` so that the switch
  ``e -> t -> m``, started at ``rho'`` / ``eps^e'``, finishes its ramp-down
  before ``||J^dagger||`` reaches ``rho`` or ``d(q, F^c)`` falls to ``eps^e``;
* ``eps^m' < delta^p < ||f||`` for the ``m <-> p`` guards (17) and (21);
* ``Delta tau^t`` small enough for the maximal rates: over the exposure time
  of a switch, the worst rate of ``||J^dagger||`` (resp. ``d(q, F^c)``,
  ``<R e1, p_em>``) cannot close the gap ``rho - rho'`` (resp.
  ``eps^e' - eps^e``, ``eps^m' - eps^m``);
* ``q*`` well inside the e region: ``||J^dagger(q*)|| < rho'``,
  ``d(q*, F^c) > eps^e'``, and outside the p region.

Discrete time.  The controller acts every ``dt`` with zero-order hold and
its guards are *predictive* (they test the state one step ahead under the
e-law, as the paper asks: "predict the possibility of (10) being violated and
initiate the switch prior to this happening"), so after a switch is started
the outgoing law acts for ``sum_{j<K} (1 - j/K) dt = (K + 1) dt / 2`` of
full-speed time, with ``K = Delta tau^t / dt``: that is the exposure time.

Rates.  In mode e the arm's input is ``u_q = J^dagger w``, so
``||J^dagger||`` changes at most at ``L_J ||w||`` where
``L_J = max ||J^dagger^T grad ||J^dagger|| ||`` over ``||J^dagger|| <= rho``,
and ``d(q, F^c)`` (1-Lipschitz in ``q``) at most at ``rho ||w||``.  The
controller caps ``||w||`` at

    w_cap(q) = min(w_max, (rho - ||J^dagger||) / (L_J T), (d(q, F^c) - eps^e) / (rho T))

with ``T`` the exposure time, so whichever state a guard fires in, the
ramp-down cannot carry ``||J^dagger||`` past ``rho`` or ``d(q, F^c)`` below
``eps^e``: the margin conditions hold by construction, and the end effector
moves fast far from the thresholds and slows near them.  What remains to
check is that the speed left at the guard thresholds,
``(rho - rho') / (L_J T)`` and ``(eps^e' - eps^e) / (rho T)``, is at least
``min_guard_speed`` -- otherwise the guards are reached too slowly to be
useful; this is where ``Delta tau^t`` meets the rates.  ``L_J`` has no closed
form; it is estimated by sampling ``F`` (an estimate with a safety factor, not
a proof).  In mode m the bearing of the end effector in the platform frame
turns at most at ``bearing_rate`` [rad/s], which bounds the rate of the
cosine used by the designed guards: ``bearing_rate T < eps^m'``.

The first half of ``e -> t -> m`` ramps down the e-law's scale at the switch
(:mod:`.hybrid`), and the e-law keeps its own cap at every state, so where its
own scale is the smaller it acts in full for a step.  The cap still closes
the margins: with ``||w|| <= (rho - ||J^dagger||) / (L_J T)`` a step closes at
most ``dt / T`` of the gap ``rho - ||J^dagger||`` that is left (and likewise of
``d(q, F^c) - eps^e``), so neither is reached, whatever the ramp.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields, replace

import numpy as np

from mobman.controllers.laws import PLATFORM_LAWS, body_offset
from mobman.envs.robot import RobotDescription, check_finite, check_number

VARIANTS = ("designed", "paper")

#: Factor applied to sampled rate estimates before they are used [-].
RATE_SAFETY = 1.25

#: ``c`` of the eased ramp up of mode t, ``y + c (y - y^3) / 2`` (:func:`transition_gain`) [-].
RAMP_EASE = 0.6

#: Smallest ``|cos beta(q*)|`` the designed variant accepts (see :func:`derive_parameters`) [-].
MIN_COS_BETA_STAR = 0.15


def transition_gain(steps: int, half: int) -> float:
    """``g`` of equation (23) after ``steps`` of the ``2 half`` periods of mode t [-].

    Down linearly, ``1 - steps / half``, over the outgoing law (the exposure
    time below assumes it); up eased, ``y + c (y - y^3) / 2`` with
    ``y = steps / half - 1`` and ``c =`` :data:`RAMP_EASE`: slope ``1 + c / 2``
    from 0 and ``1 - c`` into 1, so the ramp steps least where the incoming
    law's own change adds in full (the rate bound of :mod:`.hybrid`).  A kernel
    (see :mod:`mobman.controllers.batched`).
    """
    if steps <= half:
        return 1.0 - steps / half
    y = steps / half - 1.0
    return y + RAMP_EASE * 0.5 * (y - y * y * y)


def residual_cap(
    jpinv_norm: float, margin: float, w_max: float, rho: float, eps_e: float, per_jpinv: float, per_margin: float
) -> float:
    """``w_cap(q) = max(0, min(w_max, (rho - ||J^dagger||) per_jpinv, (d(q, F^c) - eps^e) per_margin))`` [m/s].

    A kernel (see :mod:`mobman.controllers.batched`); ``per_jpinv``, ``per_margin``
    are :meth:`HybridParameters.cap_coefficients`.
    """
    cap = w_max
    by_jpinv = (rho - jpinv_norm) * per_jpinv
    if by_jpinv < cap:
        cap = by_jpinv
    by_margin = (margin - eps_e) * per_margin
    if by_margin < cap:
        cap = by_margin
    return cap if cap > 0.0 else 0.0


def transition_exposure(half: int, dt: float) -> float:
    """``dt sum_{j < K} g_j``: the full-speed time of the outgoing law over the ramp-down of t [s]."""
    return dt * sum(transition_gain(j, half) for j in range(half))


@dataclass(frozen=True)
class HybridParameters:
    """Every tunable of the hybrid controller (symbols as in the paper).

    Attributes
    ----------
    rho, rho_prime:
        ``rho`` bounds ``||J^dagger||`` in e (10); ``rho'`` starts ``e -> m`` (12) [1/m].
    eps_e, eps_e_prime:
        ``eps^e`` bounds ``d(q, F^c)`` from below at all times (11); ``eps^e'`` starts ``e -> m`` (12).
    delta_m_prime:
        Radius of the ball around ``q*`` that ends m (16) [rad or m].
    eps_m_prime, delta_p:
        Guards (17) and (21).  Designed variant: cosines of the angle between
        the heading and ``p_em`` (``|<R e1, p_em>| / ||p_em||``), so that p
        always ends; paper variant: lengths [m] as printed.
    delta_tau_t:
        Half of the time spent in t (23) [s]; a whole number of control periods.
    ee_gain, ee_speed:
        ``u_e = ee_gain (p* - p_e)`` capped at ``ee_speed`` [1/s, m/s].
    w_max:
        Upper cap on ``||w|| = ||u_e - u_v R e1 - u_omega S p_em||`` in e [m/s]
        (the state-dependent cap of the module docstring never exceeds it).
    min_guard_speed:
        Smallest acceptable cap at the guard thresholds of (12) [m/s].
    joint_gain:
        Gain of the linear law ``q -> q*`` in m [1/s].
    bearing_gain, bearing_rate:
        Designed m: the platform-frame bearing of ``p_em`` is driven to its
        value at ``q*`` at rate ``min(bearing_gain |error|, bearing_rate)`` [1/s, rad/s].
    platform_turn_rate:
        Designed p: ``|u_omega^p|`` [rad/s].  Paper p: gain on ``|<p_em, R e2>|`` [1/s].
    shaping_cosine:
        Designed m: below ``|cos beta| = shaping_cosine`` the joint rates of m
        shrink by ``(cos beta / shaping_cosine)^2``, so the platform inputs of
        (18), which divide by ``cos beta``, stay Lipschitz and vanish
        continuously where ``cos beta`` crosses 0 [-].
    stretch_jpinv, min_stretch_factor:
        Designed m: above ``||J^dagger|| = stretch_jpinv`` (toward stretched
        shapes, where the radial speed of the end effector changes sign fast)
        the joint rates shrink by ``max(min_stretch_factor, stretch_jpinv /
        ||J^dagger||)``; the floor lets m cross a singular shape on its way to
        ``q*`` [1/m, -].
    fold_fraction, min_fold_factor:
        Designed m: within ``fold_fraction`` times the arm's reach of ``p_m``
        (a folded arm, whose bearing the joints turn as fast as ``1 / ||b||``)
        the joint rates shrink by ``max(min_fold_factor, ||b|| / (fold_fraction
        reach))``, so q1's bearing law, which undoes that turn, stays
        Lipschitz; the floor moves an arm folded onto ``p_m`` off it [-, -].
    platform_law, platform_gain, platform_speed:
        Platform inputs in e (see :func:`mobman.controllers.laws.platform_inputs`).
    variant:
        ``"designed"`` (returns to e, see the docs) or ``"paper"`` (the literal laws).
    """

    rho: float = 5.0
    rho_prime: float = 4.0
    eps_e: float = 0.1
    eps_e_prime: float = 0.25
    delta_m_prime: float = 0.05
    eps_m_prime: float = 0.12
    delta_p: float = 0.3
    delta_tau_t: float = 0.25
    ee_gain: float = 1.0
    ee_speed: float = 0.8
    w_max: float = 1.0
    min_guard_speed: float = 0.05
    joint_gain: float = 2.0
    bearing_gain: float = 2.0
    bearing_rate: float = 1.0
    platform_turn_rate: float = 1.0
    shaping_cosine: float = 0.3
    min_stretch_factor: float = 0.3
    stretch_jpinv: float = 1.5
    fold_fraction: float = 0.333
    min_fold_factor: float = 0.1
    platform_law: str = "track"
    platform_gain: float = 1.0
    platform_speed: float = 0.8
    variant: str = "designed"

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if item.type == "float" or isinstance(value, float):
                object.__setattr__(self, item.name, check_finite(item.name, value))
        positive = (
            "rho", "rho_prime", "eps_e", "eps_e_prime", "delta_m_prime", "eps_m_prime", "delta_p",
            "delta_tau_t", "ee_gain", "ee_speed", "w_max", "min_guard_speed", "joint_gain", "bearing_gain",
            "bearing_rate", "platform_turn_rate", "shaping_cosine", "min_stretch_factor", "stretch_jpinv",
            "fold_fraction", "min_fold_factor", "platform_gain", "platform_speed",
        )  # fmt: skip
        for name in positive:
            check_number(name, getattr(self, name))
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {VARIANTS}, got {self.variant!r}")
        if self.platform_law not in PLATFORM_LAWS:
            raise ValueError(f"platform_law must be one of {PLATFORM_LAWS}, got {self.platform_law!r}")
        if not self.rho_prime < self.rho:
            raise ValueError(f"need 0 < rho' < rho, got rho'={self.rho_prime} and rho={self.rho}")
        if not self.eps_e < self.eps_e_prime:
            raise ValueError(f"need 0 < eps^e < eps^e', got eps^e={self.eps_e} and eps^e'={self.eps_e_prime}")
        if not self.eps_m_prime < self.delta_p:
            raise ValueError(f"need eps^m' < delta^p, got eps^m'={self.eps_m_prime} and delta^p={self.delta_p}")
        if self.variant == "designed" and not self.delta_p < 1.0:
            raise ValueError(f"the designed guards are cosines: need delta^p < 1, got delta^p={self.delta_p}")

    @property
    def relative_thresholds(self) -> bool:
        """Guards (17) and (21) on the cosine (designed) or on the length (paper)."""
        return self.variant == "designed"

    def steps_in_half_transition(self, dt: float) -> int:
        """``K = Delta tau^t / dt``; raises unless it is a whole number >= 1."""
        ratio = self.delta_tau_t / dt
        steps = round(ratio)
        if steps < 1 or abs(ratio - steps) > 1e-6:
            raise ValueError(f"delta_tau_t={self.delta_tau_t} must be a whole number (>= 1) of control periods dt={dt}")
        return steps

    def exposure_time(self, dt: float) -> float:
        """Full-speed time the outgoing law still acts after a predictive guard fires [s].

        ``dt sum_{j < K} g_j`` with ``g_j`` the ramp of t (:func:`transition_gain`) ``j`` periods after the switch.
        """
        return transition_exposure(self.steps_in_half_transition(dt), dt)

    def cap_coefficients(self, rates: Rates, dt: float) -> tuple[float, float]:
        """``(1 / (L_J T), 1 / (rho T))`` of the cap on ``||w||`` (module docstring) [1/s]."""
        exposure = self.exposure_time(dt)
        per_jpinv = 1.0 / (rates.jpinv_rate_per_w * exposure) if rates.jpinv_rate_per_w > 0.0 else math.inf
        return per_jpinv, 1.0 / (self.rho * exposure)

    def w_cap(self, jpinv_norm: float, margin: float, coefficients: tuple[float, float]) -> float:
        """The state-dependent cap on ``||w||`` in e (module docstring) [m/s].

        ``coefficients`` come from :meth:`cap_coefficients`.
        """
        per_jpinv, per_margin = coefficients
        return residual_cap(jpinv_norm, margin, self.w_max, self.rho, self.eps_e, per_jpinv, per_margin)

    def validate_for(self, robot: RobotDescription, dt: float, rates: Rates | None = None) -> None:
        """Check every condition that involves the robot, ``dt`` and the maximal rates.

        Raises ``ValueError`` naming the violated inequality.
        """
        exposure = self.exposure_time(dt)
        q_star = np.asarray(robot.q_star)
        kinematics = robot.kinematics
        norm_star = kinematics.jpinv_norm(q_star)
        if not norm_star < self.rho_prime:
            raise ValueError(
                f"q*={_format_q(robot.q_star)} is too close to a singular configuration: need ||J^dagger(q*)|| < "
                f"rho', got {norm_star:.4g} >= rho'={self.rho_prime}; move q* away from the singularity (or raise "
                "rho' and rho)"
            )
        margin_star = robot.feasible_set.margin(q_star)
        if not margin_star > self.eps_e_prime + self.delta_m_prime:
            raise ValueError(
                f"q*={_format_q(robot.q_star)} is too close to a joint limit: need d(q*, F^c) > eps^e' + delta^m', "
                f"got {margin_star:.4g} <= {self.eps_e_prime + self.delta_m_prime:.4g}; move q* at least "
                f"{self.eps_e_prime + self.delta_m_prime - margin_star:.4g} further from the nearest limit"
            )
        _check_bearing_at_q_star(robot, self.variant)
        bx, by = body_offset(kinematics, q_star)
        length = math.hypot(bx, by)
        value = abs(bx) / length if self.relative_thresholds else abs(bx)
        label = "|<R e1, p_em>| / ||p_em||" if self.relative_thresholds else "|<R e1, p_em>|"
        if not value > self.delta_p:
            raise ValueError(
                f"q*={_format_q(robot.q_star)} lies in the platform-mode region: need {label} at q* > delta^p, "
                f"got {value:.4g} <= {self.delta_p}"
            )
        if not self.relative_thresholds:
            f_norm = math.hypot(*kinematics.forward(q_star))
            if not self.delta_p < f_norm:
                raise ValueError(f"need delta^p < ||f(q*)||, got delta^p={self.delta_p} >= {f_norm:.4g}")
        rates = rates or estimate_rates(robot, self)
        speed_rho = (
            (self.rho - self.rho_prime) / (rates.jpinv_rate_per_w * exposure) if rates.jpinv_rate_per_w else math.inf
        )
        if not speed_rho >= self.min_guard_speed:
            raise ValueError(
                f"need (rho - rho') / (L_J (K+1) dt / 2) >= min_guard_speed, got {speed_rho:.4g} < "
                f"{self.min_guard_speed} "
                "(lower delta_tau_t or widen rho - rho')"
            )
        speed_eps = (self.eps_e_prime - self.eps_e) / (self.rho * exposure)
        if not speed_eps >= self.min_guard_speed:
            raise ValueError(
                f"need (eps^e' - eps^e) / (rho (K+1) dt / 2) >= min_guard_speed, got {speed_eps:.4g} < "
                f"{self.min_guard_speed} (lower delta_tau_t or widen eps^e' - eps^e)"
            )
        if self.relative_thresholds:
            turn = self.bearing_rate * exposure
            if not turn < self.eps_m_prime:
                raise ValueError(
                    f"need bearing_rate (K+1) dt / 2 < eps^m' (so eps^m > 0), got {turn:.4g} >= {self.eps_m_prime}"
                )


def _format_q(q) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in q) + ")"


def cos_beta_at_q_star(robot: RobotDescription) -> float:
    """``|cos beta(q*)| = |<R e1, p_em>| / ||p_em||`` at ``q*``: how far ahead of the axle ``q*`` puts ``p_e`` [-]."""
    bx, by = body_offset(robot.kinematics, robot.q_star)
    length = math.hypot(bx, by)
    return abs(bx) / length if length > 0.0 else 0.0


def _check_bearing_at_q_star(robot: RobotDescription, variant: str) -> None:
    """Refuse a ``q*`` that puts the end effector (nearly) abeam of the platform (designed variant).

    Mode m divides by ``<R e1, p_em>`` (18), and the designed thresholds and
    bearing rate are fractions of ``|cos beta(q*)|``: below
    :data:`MIN_COS_BETA_STAR` m turns the platform too slowly to end.
    """
    if variant != "designed":
        return
    value = cos_beta_at_q_star(robot)
    if not value >= MIN_COS_BETA_STAR:
        raise ValueError(
            f"q*={_format_q(robot.q_star)} puts the end effector nearly abeam of the platform: |cos beta(q*)|="
            f"{value:.4g}, needs at least {MIN_COS_BETA_STAR:g} (mode m divides by <R e1, p_em>, equation 18); "
            "choose a q* whose end effector lies further ahead of or behind the wheel axle"
        )


@dataclass(frozen=True)
class Rates:
    """Sampled worst-case rates used by the margin conditions.

    Attributes
    ----------
    jpinv_rate_per_w:
        ``L_J``: max of ``||J^dagger^T grad_q ||J^dagger|| ||`` over sampled ``q``
        with ``||J^dagger|| <= rho``, times :data:`RATE_SAFETY` [1/m^2].
    samples:
        Number of configurations that entered the maximum.
    """

    jpinv_rate_per_w: float
    samples: int


_RATE_CACHE: dict[tuple, Rates] = {}


def estimate_rates(robot: RobotDescription, params: HybridParameters, samples: int = 4000, seed: int = 0) -> Rates:
    """Estimate ``L_J`` by sampling ``F`` (cached per robot and thresholds).

    The gradient of ``||J^dagger||`` is a central difference of the shared
    closed-form norm.  This is a sampled estimate, not a bound.  Where the
    batched core (:mod:`mobman.envs.batched`) is loaded, the perturbed norms
    come from its compiled loop over every sample at once, otherwise one at a
    time: the same function on the same numbers, so the same estimate.
    """
    key = (robot, params.rho, params.rho_prime, samples, seed)
    if key in _RATE_CACHE:
        return _RATE_CACHE[key]
    kinematics = robot.kinematics
    rng = np.random.default_rng(seed)
    step = 1e-6
    kept = []  # (q, its state) of the samples with ||J^dagger|| <= rho
    for _ in range(samples):
        q = robot.feasible_set.sample(rng)
        state = kinematics.evaluate(q)
        if state.jpinv_norm <= params.rho:
            kept.append((q, state))
    worst = 0.0
    if kept:
        gradients = _norm_gradients(robot, np.array([q for q, _ in kept]), step)  # (samples, n)
        J = np.array([state.J for _, state in kept])  # (samples, 2, n)
        pinv_t = np.linalg.solve(J @ J.transpose(0, 2, 1), J)  # (J^dagger)^T of each
        worst = float(np.linalg.norm((pinv_t @ gradients[:, :, None])[:, :, 0], axis=1).max())
    rates = Rates(RATE_SAFETY * worst, len(kept))
    _RATE_CACHE[key] = rates
    return rates


def _norm_gradients(robot: RobotDescription, q: np.ndarray, step: float) -> np.ndarray:
    """Central differences of ``||J^dagger||`` at each row of ``q`` (shape ``(samples, n)``), step ``step``."""
    samples, n = q.shape
    shifted = np.repeat(q[:, None, None, :], 2, axis=2).repeat(n, axis=1)  # (samples, n, 2, n)
    for i in range(n):
        shifted[:, i, 0, i] += step
        shifted[:, i, 1, i] -= step
    rows = shifted.reshape(-1, n)
    batched = sys.modules.get("mobman.envs.batched")
    if batched is not None:  # the compiled loop over every row at once
        norms = np.empty(len(rows))
        batched.jpinv_norm_rows(rows, robot.kinematics.geometry.arrays(), norms)
    else:  # the same function, a row at a time
        norms = np.array([robot.kinematics.measure(row)[2] for row in rows.tolist()])
    above, below = norms.reshape(samples, n, 2).transpose(2, 0, 1)
    return (above - below) / (2.0 * step)


def derive_parameters(robot: RobotDescription, dt: float, **overrides) -> HybridParameters:
    """A consistent parameter set for ``robot`` at control period ``dt``.

    Procedure (each step mirrors a condition of :meth:`HybridParameters.validate_for`):

    1. take ``rho``, ``rho'``, ``eps^e``, ``delta_tau_t`` and the gains from
       ``overrides`` or the defaults; ``delta_tau_t`` is rounded to a whole
       number of periods (at least one);
    2. refuse a ``q*`` the controller cannot honour, naming ``q*``, the
       quantity and the value it needs: ``d(q*, F^c)`` below
       ``eps^e + delta^m' + 2 min_guard_speed rho (K + 1) dt / 2`` (no room for
       the switch ``e -> t -> m`` between ``q*`` and the limits), and, designed
       variant, ``|cos beta(q*)| < MIN_COS_BETA_STAR`` (the end effector nearly
       abeam of the platform, where (18) is singular and the bearing rate of
       step 5 collapses);
    3. estimate ``L_J`` by sampling;
    4. put ``eps^e'`` between ``eps^e`` and ``d(q*, F^c) - delta^m'``: twice the
       gap that leaves ``min_guard_speed`` at the guard, but no more than half the room;
    5. designed variant: ``delta^p`` = the smaller of 0.3 and 0.6 x the
       cosine at ``q*``, ``eps^m' = 0.4 delta^p``, and ``bearing_rate`` so that
       ``bearing_rate (K + 1) dt / 2 = 0.8 eps^m'``;  paper variant:
       ``delta^p = 0.3 ||f(q*)||`` and ``eps^m' = 0.4 delta^p`` [m];
    6. validate the result for the robot (:meth:`HybridParameters.validate_for`).
    """
    base = HybridParameters(**overrides)
    steps = max(1, round(base.delta_tau_t / dt))
    base = replace(base, delta_tau_t=steps * dt)
    exposure = transition_exposure(steps, dt)
    margin_star = robot.feasible_set.margin(robot.q_star)
    # eps^e' - eps^e must leave min_guard_speed at the guard (validate_for), and derived it takes at most half the room
    gap = base.min_guard_speed * base.rho * exposure
    needed = base.eps_e + base.delta_m_prime + 2.0 * gap
    if "eps_e_prime" not in overrides and not margin_star >= needed:
        raise ValueError(
            f"q*={_format_q(robot.q_star)} is too close to a joint limit: d(q*, F^c)={margin_star:.4g}, needs at "
            f"least {needed:.4g} (eps^e={base.eps_e:g} + delta^m'={base.delta_m_prime:g} + twice the gap "
            f"{gap:.4g} of the switch e -> t -> m); move q* at least {needed - margin_star:.4g} further from the "
            "nearest limit"
        )
    _check_bearing_at_q_star(robot, base.variant)
    rates = estimate_rates(robot, base)
    room = margin_star - base.delta_m_prime - base.eps_e
    eps_e_prime = overrides.get(
        "eps_e_prime", base.eps_e + min(0.5 * room, max(2.0 * base.min_guard_speed * base.rho * exposure, 0.1 * room))
    )
    kinematics = robot.kinematics
    bx, by = body_offset(kinematics, robot.q_star)
    if base.variant == "designed":
        cosine = abs(bx) / math.hypot(bx, by)
        delta_p = overrides.get("delta_p", min(0.3, 0.6 * cosine))
        eps_m_prime = overrides.get("eps_m_prime", 0.4 * delta_p)
        bearing_rate = overrides.get("bearing_rate", 0.8 * eps_m_prime / exposure)
    else:
        f_norm = math.hypot(*kinematics.forward(robot.q_star))
        delta_p = overrides.get("delta_p", min(0.3 * f_norm, 0.6 * abs(bx)))
        eps_m_prime = overrides.get("eps_m_prime", 0.4 * delta_p)
        bearing_rate = base.bearing_rate
    params = replace(
        base,
        eps_e_prime=eps_e_prime,
        delta_p=delta_p,
        eps_m_prime=eps_m_prime,
        bearing_rate=bearing_rate,
    )
    params.validate_for(robot, dt, rates)
    return params
