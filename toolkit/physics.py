"""Derived physics, computed once and handed to every engine (SI units).

The contact model every engine reproduces:

* normal force ``Fn = kn*delta + cn*vn`` (vn: approach speed), with a dashpot
  ``cn = 2*zeta*sqrt(m_eff*kn)``, ``m_eff = m1*m2/(m1+m2)`` (against a wall ``m_eff = m``). With
  ``material.no_tension`` (the default, as in YADE's ViscEl law) Fn is clipped at zero when the dashpot
  would pull. zeta is :func:`damping_ratio`: solved so that a head-on impact rebounds at exactly the
  scene's restitution, clip included (``restitution_model = "exact"``, the default), or the textbook
  ``-ln e / sqrt(pi^2 + ln^2 e)`` of the unclipped law (``"linear"``; with the clip the rebound is
  faster, see :func:`restitution_clipped`).
* tangential force: Cundall's incremental spring ``kt``, capped at ``mu*max(Fn, 0)`` (rescaled on
  sliding; no friction while the dashpot pulls); the contact point is the middle of the overlap, so
  the arm of its moment is ``r - delta/2`` (as in YADE's ScGeom and LIGGGHTS).
* rolling resistance, ``material.rolling_model``, with ``r_eff = r1*r2/(r1+r2)`` (wall: r):
  ``"constant"``: a torque ``mu_r * r_eff * |Fn|`` opposing the relative spin (the dissertation's; no
  static regime: a grain held by it on a slope creeps); ``"epsd"``: the elastic-plastic spring-dashpot
  of Iwashita & Oda (1998) and Ai et al. (2011, model C): a spring torque ``M -= k_r * (w1 - w2) dt``
  per contact, ``k_r = rolling_stiffness * kt * r_eff^2`` (:func:`rolling_stiffness`), capped at
  ``mu_r * r_eff * max(Fn, 0)``, plus a dashpot ``rolling_damping * 2 sqrt(I_r k_r)`` below the cap
  (``1/I_r = sum 1/(I + m r^2)``). A grain then stands on a slope up to ``tan(theta) = mu_r`` and
  rolls at the cap beyond it.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq


def mass(scene, r):
    """Particle mass (kg) for radius r (m): sphere 4/3*pi*r^3*rho, disk pi*r^2*t*rho."""
    r = np.asarray(r, dtype=float)
    rho = scene.material.density
    if scene.shape == "disk":
        return math.pi * r**2 * scene.thickness * rho
    return 4.0 / 3.0 * math.pi * r**3 * rho


def inertia_factor(scene) -> float:
    """I / (m r^2): 2/5 for a sphere, 1/2 for a disk."""
    return 0.5 if scene.shape == "disk" else 0.4


def erotate_sphere_factor(scene) -> float:
    """What LAMMPS' and LIGGGHTS' ``compute erotate/sphere`` (which assumes I = 2/5 m r^2) must be
    multiplied by to give the scene's rotational energy: 1 for spheres, 1.25 for disks."""
    return inertia_factor(scene) / 0.4


def inertia(scene, r, m=None):
    """Moment of inertia about z (kg m^2)."""
    r = np.asarray(r, dtype=float)
    m = mass(scene, r) if m is None else m
    return inertia_factor(scene) * m * r**2


def rocking_inertia(scene, r, m=None):
    """Moment of inertia (kg m^2) of a grain about a point of its rim, I + m r^2: what a rolling
    contact rocks it about."""
    r = np.asarray(r, dtype=float)
    m = mass(scene, r) if m is None else m
    return inertia(scene, r, m) + m * r**2


def zeta(e: float) -> float:
    """Damping ratio of a linear spring-dashpot that gives restitution e (no clipping): the textbook
    ``-ln e / sqrt(pi^2 + ln^2 e)``."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le**2)


@functools.lru_cache(maxsize=256)
def zeta_clipped(e: float) -> float:
    """Damping ratio whose head-on impact rebounds at exactly e when the force is clipped at zero:
    the root of ``restitution_of(z, True) = e`` (one-dimensional, monotone; computed once per e).

    Every e in (0, 1] is reachable: the clipped restitution falls from 1 at z = 0 through e^-2 at
    critical damping to 0 like 1/(4 z^2); below e = e^-2 = 0.135 the dashpot is overdamped (z > 1)."""
    if e >= 1.0:
        return 0.0
    hi = 1.0
    while restitution_of(hi, True) > e:
        hi *= 2.0
    return float(brentq(lambda z: restitution_of(z, True) - e, 0.0, hi, xtol=1e-15, rtol=1e-14))


def damping_ratio(material) -> float:
    """The normal dashpot's damping ratio zeta that every engine is given for ``material`` (0 when the
    scene has no viscous damping): ``cn = 2*zeta*sqrt(m_eff*kn)``.

    ``material.restitution_model = "exact"`` (the default): zeta is solved so that a head-on impact of
    the scene's own law rebounds at exactly ``material.restitution`` (with the no-tension clip that is
    :func:`zeta_clipped`; without it the textbook :func:`zeta`). ``"linear"``: the textbook zeta whatever
    the clip, so a clipped contact rebounds faster than asked (0.55 for 0.5, see
    :func:`restitution_clipped`)."""
    if not material.viscous:
        return 0.0
    if material.no_tension and material.restitution_model == "exact":
        return zeta_clipped(material.restitution)
    return zeta(material.restitution)


def restitution(material) -> float:
    """Head-on restitution a contact of ``material`` really shows (the model's, before any time-step
    error): ``material.restitution`` unless the linear mapping is asked for with the clip."""
    if not material.viscous:
        return 1.0
    return restitution_of(damping_ratio(material), material.no_tension)


def restitution_words(material) -> str:
    """How the dashpot was chosen, in words, for engine inputs and ``runout check``."""
    if not material.viscous:
        return "no normal dashpot"
    e = restitution(material)
    clip = "with the no-tension clip" if material.no_tension else "without the clip (the dashpot may pull)"
    if material.no_tension and material.restitution_model == "linear":
        return (f"textbook mapping of restitution {material.restitution:g} (restitution_model = \"linear\"): "
                f"head-on restitution {e:.4g} {clip}")
    return f"head-on restitution {e:.4g} {clip}"


def effective_mass(m1, m2):
    """The reduced mass m1*m2/(m1 + m2) (kg) of a contact between two grains; against a wall (infinitely
    heavy) a contact's effective mass is the grain's own, m1."""
    return m1 * m2 / (m1 + m2)


def dashpot(scene, m_eff):
    """Normal dashpot coefficient cn (kg/s) for a contact of effective mass m_eff (kg)."""
    return 2.0 * damping_ratio(scene.material) * np.sqrt(np.asarray(m_eff, dtype=float) * scene.material.kn)


def contact_time(k: float, m_eff: float, e: float) -> float:
    """Duration (s) of a linear spring-dashpot impact without clipping: pi / omega_d."""
    z = zeta(e)
    return math.pi / (math.sqrt(k / m_eff) * math.sqrt(1.0 - z * z))


def _clipped_end(z: float) -> tuple[float, float]:
    """(t*, e) of a clipped head-on impact with damping ratio z > 0: the time (in 1/omega_n) where the
    force x + 2 z x' of x'' + 2 z x' + x = 0, x(0) = 0, x'(0) = 1 first reaches zero, and the rebound
    speed -x'(t*) there."""
    if z < 1.0:
        wd = math.sqrt(1.0 - z * z)
        phase = math.pi - math.atan2(2.0 * z * wd, 1.0 - 2.0 * z * z)   # omega_d t* in (0, pi)
        t = phase / wd
        return t, -math.exp(-z * t) * (math.cos(phase) - z / wd * math.sin(phase))
    if z == 1.0:
        return 2.0, math.exp(-2.0)
    s = math.sqrt(z * z - 1.0)
    l1, l2 = -z + s, -z - s
    t = math.log((1.0 + 2.0 * z * l2) / (1.0 + 2.0 * z * l1)) / (2.0 * s)
    return t, -(l1 * math.exp(l1 * t) - l2 * math.exp(l2 * t)) / (2.0 * s)


def restitution_of(z: float, no_tension: bool) -> float:
    """Head-on restitution that a linear spring-dashpot of damping ratio z gives (the inverse of the
    dashpot mapping), with the force clipped at zero (``no_tension``) or not.

    Closed form on the damped oscillator. Unclipped, the contact ends when the overlap returns to zero,
    at t = pi/omega_d: e = exp(-pi z / sqrt(1 - z^2)), and never for z >= 1 (e = 0). Clipped, it ends
    where the force reaches zero, before the overlap does (Schwager & Poeschel 2007; YADE's ViscElMat
    en -> cn uses the same three branches: under-, critically and overdamped)."""
    if z <= 0.0:
        return 1.0
    if not no_tension:
        return math.exp(-math.pi * z / math.sqrt(1.0 - z * z)) if z < 1.0 else 0.0
    return _clipped_end(z)[1]


def impact_duration(k: float, m_eff: float, z: float, no_tension: bool) -> float:
    """Duration (s) of a head-on impact of stiffness k (N/m), effective mass m_eff (kg) and damping
    ratio z: pi/omega_d unclipped (inf from critical damping on), the force's zero when clipped."""
    wn = math.sqrt(k / m_eff)
    if z <= 0.0:
        return math.pi / wn
    if not no_tension:
        return math.pi / (wn * math.sqrt(1.0 - z * z)) if z < 1.0 else math.inf
    return _clipped_end(z)[0] / wn


def restitution_clipped(e: float) -> float:
    """Restitution a linear spring-dashpot set up for e by the textbook mapping really gives when the
    force is clipped at zero (what ``restitution_model = "linear"`` gives)."""
    return restitution_of(zeta(e), no_tension=True)


def pull_impulse(z: float) -> float:
    """Impulse of the pulling phase of an unclipped head-on impact (dashpot pull after the force
    passes zero), per unit m_eff * approach speed: the clipped rebound minus the unclipped one."""
    if z <= 0.0:
        return 0.0
    return restitution_of(z, True) - restitution_of(z, False)


def epsd(material) -> bool:
    """Whether the scene's rolling resistance is the elastic-plastic spring-dashpot (and acts)."""
    return material.rolling_model == "epsd" and material.rolling_friction > 0 and material.kt > 0


def rolling_dashpot(material, kr, rocking_inertia_pair):
    """The epsd rolling dashpot (N m s/rad) below the cap: rolling_damping x its critical value
    2*sqrt(I_r*k_r) for the torque spring k_r (N m/rad) and the pair's rocking inertia I_r (kg m^2,
    [sum of 1/(I + m r^2)]^-1; a grain on a wall: its own I + m r^2)."""
    return material.rolling_damping * 2.0 * math.sqrt(rocking_inertia_pair * kr)


def rolling_stiffness(scene, reff):
    """Rolling spring k_r (N m/rad) of a contact of effective radius reff (m): rolling_stiffness x kt x
    reff^2 -- LAMMPS' ``rolling sds`` k_roll = kt (N/m) acting at the arm reff, and LIGGGHTS' epsd2."""
    return scene.material.rolling_stiffness * scene.material.kt * np.asarray(reff, dtype=float) ** 2


def _wall_modes(scene, r: float, kr: float) -> tuple[float, float]:
    """Squared angular frequencies (rad^2/s^2) (slow, fast) of a grain of radius r on a rigid wall,
    held by the tangential spring kt at the arm r and by a rolling spring kr: the eigenvalues of
    M^-1 K, M = diag(m, I), K = [[kt, kt r], [kt r, kt r^2 + kr]] (the normal mode is apart). The slow
    mode is the grain rocking about its contact point, the fast one the tangential-rotational mode."""
    m = float(mass(scene, r))
    inertia_ = float(inertia(scene, r, m))
    kt = scene.material.kt
    tr = kt / m + (kt * r * r + kr) / inertia_
    det = kt * kr / (m * inertia_)
    root = math.sqrt(max(tr * tr / 4.0 - det, 0.0))
    return max(tr / 2.0 - root, 0.0), tr / 2.0 + root


def rocking_period(scene, r: float) -> float:
    """Period (s) of a grain of radius r (m) rocking on a flat wall under the epsd rolling spring
    without slipping (the slow mode of :func:`_wall_modes`; k_r = rolling_stiffness kt r^2); inf
    without the spring."""
    if not epsd(scene.material):
        return math.inf
    slow, _ = _wall_modes(scene, r, float(rolling_stiffness(scene, r)))
    return 2.0 * math.pi / math.sqrt(slow) if slow > 0 else math.inf


def critical_time_step(scene, rmin: float) -> dict:
    """Critical step (s) of the lightest particle against a rigid wall, for each mode.

    normal: 2*sqrt(m/kn). tangential-rotational: the tangential spring drives the contact point,
    whose effective mass is m*I/(I + m r^2), so 2*sqrt(m_t/kt); with the epsd rolling spring the
    rotation is stiffer still (the fast mode of :func:`_wall_modes`, 2/omega: for a sphere and
    rolling_stiffness 1 the step is 0.79 of the one without it). The smaller is ``dt_crit``.
    A contact between two particles has half the mass, so an isolated pair is stable up to
    dt_fraction 1/sqrt(2); a dense packing (several contacts each) needs about 0.3 or less."""
    m = float(mass(scene, rmin))
    f = inertia_factor(scene)
    mt = m * f / (1.0 + f)
    normal = 2.0 * math.sqrt(m / scene.material.kn)
    tangential = 2.0 * math.sqrt(mt / scene.material.kt) if scene.material.kt > 0 else math.inf
    if epsd(scene.material):
        _, fast = _wall_modes(scene, rmin, float(rolling_stiffness(scene, rmin)))
        tangential = 2.0 / math.sqrt(fast)
    return {"normal": normal, "tangential": tangential, "dt_crit": min(normal, tangential)}


@dataclass(frozen=True)
class Schedule:
    """The step counts every engine runs a scene with (the same numbers in all three)."""
    dt: float           # s
    dt_crit: float      # s
    total: int          # steps in run.duration
    out_every: int      # steps between frames
    sample: int         # steps between kinetic-energy samples (and rest checks)
    drop_step: int      # step of the friction drop, -1 if none


def schedule(scene, rmin: float) -> Schedule:
    dt, dtc = time_step(scene, rmin)
    spec = scene.run
    out_every = max(int(round(spec.output_interval / dt)), 1)
    return Schedule(dt=dt, dt_crit=dtc, total=max(int(math.ceil(spec.duration / dt)), 1), out_every=out_every,
                    sample=max(min(out_every // 10, 2000), 1),
                    drop_step=int(round(scene.release.at / dt)) if scene.release.kind == "friction_drop" else -1)


def neighbour_skin(rmin: float, rmax: float) -> float:
    """Verlet skin (m) of the reference DEM's lists, also LIGGGHTS' neighbour skin."""
    return 0.25 * (rmin + rmax)


def time_step(scene, rmin: float) -> tuple[float, float]:
    """(dt, dt_crit) in s: the scene's fraction of the critical step."""
    dtc = critical_time_step(scene, rmin)["dt_crit"]
    return scene.run.dt_fraction * dtc, dtc


MAX_OVERLAP = 0.5           # overlap / smaller radius that stops a run as unstable (every engine)
# Engines without segment walls (YADE's boxes, LAMMPS' prisms) stand a thin solid on each segment: its
# half-thickness, in units of the smallest radius, so that its face is the segment to round-off
WALL_SLAB = 1e-9
MULTI_CONTACT_BOUND = 0.5   # dt_fraction above which grains with several contacts go unstable
DASHPOT_RESOLUTION = 0.25   # largest zeta*omega*dt of the lightest pair before restitution is badly off


def step_problem(scene, rmin: float) -> str | None:
    """Why the scene's time step cannot give a right answer whatever the engine, or None.

    The dashpot is read at the half-step velocity (central differences, as in YADE and LIGGGHTS):
    the head-on restitution of the lightest pair errs by a sawtooth in where within a step the contact
    starts, between -1.7 and +1.5 zeta*omega*dt, -0.7 to 0 of it on average (measured with the exact
    mapping: e = 0.5 at dt_fraction 0.2, zeta*omega*dt = 0.11: -14 to +9 %, mean -3 %; e = 0.3, 0.21:
    -32 to +15 %, mean -10 %). Past DASHPOT_RESOLUTION (about -40 % and worse) the run is refused rather
    than silently wrong."""
    mat = scene.material
    if not mat.viscous or mat.restitution >= 1.0:
        return None
    dt, _ = time_step(scene, rmin)
    m = float(mass(scene, rmin))
    z = damping_ratio(mat)
    res = z * math.sqrt(2.0 * mat.kn / m) * dt
    if res <= DASHPOT_RESOLUTION:
        return None
    ok = scene.run.dt_fraction * DASHPOT_RESOLUTION / res
    return (f"time step too coarse for the dashpot: restitution {mat.restitution:g} (damping ratio {z:.3g}) "
            f"needs zeta*omega*dt <= {DASHPOT_RESOLUTION:g} for the lightest pair, this step gives {res:.3g} "
            f"(restitution off by up to about -{170 * res:.0f} %); try run.dt_fraction = {math.floor(ok * 1000) / 1000:g}")


def multi_contact_problem(scene, max_contacts: int) -> str | None:
    """Above dt_fraction 0.5 a grain with two or more contacts is past its stability bound: the
    tangential-rotational mode of a contact between two free grains is stable only to 1/sqrt(2) of
    dt_crit, and each further contact lowers it (measured: a settled packing rearranges from 0.55 on,
    with the Coulomb cap hiding the growth from the energy guard)."""
    if scene.run.dt_fraction > MULTI_CONTACT_BOUND and max_contacts >= 2:
        return (f"time step above the stability bound of grains with several contacts: dt_fraction "
                f"{scene.run.dt_fraction:g} > {MULTI_CONTACT_BOUND:g} with a grain touching {max_contacts}; "
                f"try run.dt_fraction = {MULTI_CONTACT_BOUND:g}")
    return None


# ---------------------------------------------------------------------------------------------
# the at-rest rule (every engine: the reference, both YADE models, LIGGGHTS and LAMMPS)

REST_HOP = 0.01     # the highest hop, as a fraction of r_min, that a grain may be making at a stop called at rest
REST_CHECKS = 3     # the window spans at least this many check intervals (four checks in a row)


@dataclass(frozen=True)
class RestRule:
    """When a run is at rest: at every check (every ``sample`` steps, at the frames and at the friction
    drop) over ``window`` seconds in a row, the kinetic energy is below ``fraction`` x its peak since the
    release **and** no grain moves faster than ``speed``.

    The kinetic energy alone, read at one instant, is fooled by the apex of a bounce or the turning point of
    a rocking grain; and with many grains one bouncing grain is a small part of the peak. The speed bound
    catches a grain in flight whatever its share: a grain off every contact accelerates at ``g_eff`` or
    more (gravity, less Cundall's local damping), so its speed stays below ``speed`` for at most
    ``2 speed / g_eff`` about its apex, and the window is twice that at least: a grain in flight through
    the whole window is always caught, and one launched inside it left its contact slower than ``speed +
    g_eff x`` the check interval. ``speed`` is the launch speed of a hop of REST_HOP x r_min. The window
    also covers half a period of a grain rocking in the hollow of its neighbours (a pendulum of length
    2 r_max), the slowest motion of a grain in contact, and REST_CHECKS check intervals; a whole pile
    swaying more slowly than that with its kinetic energy below the fraction is not caught. ``fraction``
    0: the rule is off (the run goes to run.duration). With no gravity (or local damping 1) there is no
    flight to catch: the speed bound is off and the window is the check intervals alone."""
    fraction: float          # kinetic energy below this x its peak since the release
    speed: float             # m/s: and no grain faster (math.inf: no bound)
    window: float            # s: both at every check for this long
    window_steps: int        # the window in steps: the checks from the first quiet one span at least this
    after_step: int          # the peak and the rule count from the checks after this step (the release)
    g_eff: float             # m/s^2: the least acceleration of a grain in flight

    @property
    def on(self) -> bool:
        return self.fraction > 0

    def words(self) -> str:
        """The rule in one line (check, the result's message)."""
        if not self.on:
            return "no rest rule (run.stop_when_kinetic_below = 0): the run goes to run.duration"
        speed = f" and no grain faster than {self.speed:.3g} m/s" if math.isfinite(self.speed) else ""
        return (f"kinetic energy below {self.fraction:g} x its peak{speed} at every check for "
                f"{self.window:.3g} s")

    def as_dict(self) -> dict:
        return {"kinetic_fraction": self.fraction, "speed": self.speed if math.isfinite(self.speed) else None,
                "window": self.window, "window_steps": self.window_steps}


def rest_rule(scene, rmin: float, rmax: float, plan: "Schedule | None" = None) -> RestRule:
    """The scene's at-rest rule for grains of radii rmin..rmax (m); see :class:`RestRule`."""
    plan = schedule(scene, rmin) if plan is None else plan
    g = math.hypot(*scene.gravity)
    mat = scene.material
    g_eff = g * (1.0 - (mat.local_damping if mat.local else 0.0))
    checks = REST_CHECKS * plan.sample * plan.dt
    if g_eff > 0:
        speed = math.sqrt(2.0 * g * REST_HOP * rmin)
        window = max(4.0 * speed / g_eff, math.pi * math.sqrt(2.0 * rmax / g_eff), checks)
    else:
        speed, window = math.inf, checks
    return RestRule(fraction=scene.run.stop_when_kinetic_below, speed=speed, window=window,
                    window_steps=max(int(math.ceil(window / plan.dt)), 1), after_step=max(plan.drop_step, 0),
                    g_eff=g_eff)


# sleeping grains (run.sleep, the reference only; toolkit/dem/sleep.py)
SLEEP_SPEED = 0.1    # the sleep speed as a fraction of the at-rest rule's speed (a hop of REST_HOP x r_min)
SLEEP_ACCEL = 0.05   # the net acceleration a quiet grain stays below, as a fraction of g
SLEEP_STEPS_MIN = 20


@dataclass(frozen=True)
class SleepRule:
    """When a reference grain sleeps: slower than ``speed`` (its spin times its radius too) with its net
    acceleration below ``accel`` for ``steps`` steps in a row. It then leaves the step (not moved, its
    contacts with other sleepers and with the walls not computed) until a grain moving against it faster
    than ``speed`` wakes it, a gate is removed or the friction drops. A support that creeps away slower
    than ``speed`` wakes nothing: the sleeper stays where it was (tests/test_sleep.py holds that case as
    a known failure).

    ``speed`` is a tenth of the at-rest rule's (:class:`RestRule`): a sleeper is ten times slower than a
    grain the run already calls at rest. ``accel`` is 5 % of g: gravity balanced by the contacts to within
    that. ``steps`` is the time a grain at ``accel`` takes to gain ``speed``, ``speed / (accel dt)`` (and at
    least SLEEP_STEPS_MIN): a grain merely at the turning point of a slow rock is not quiet that long. A
    contact's force changes by about k v dt a step, so the wake speed is the same bound on the force
    change a step, k ``speed`` dt.

    Not a wake (tried): a sleeper's net force at a full step. At ``speed`` a contact's dashpot (c v) can carry a
    load of the order of the grain's weight, so stopping a grain moves its force balance by up to that
    much (measured on a settled small column: with a wake at 0.5-0.95 g of net acceleration, a tenth of
    the grains stayed asleep and the rest woke and slept in turn); a sleep speed the dashpot cannot feel
    (3e-5 m/s there) is never reached by a pile under the constant rolling torque, whose grains creep at
    about 1e-4 m/s for good."""
    speed: float      # m/s
    accel: float      # m/s^2
    steps: int

    def words(self) -> str:
        return (f"a grain slower than {self.speed:.3g} m/s (spin x radius too) with its net acceleration below "
                f"{self.accel:.3g} m/s^2 for {self.steps} steps sleeps until a grain moving against it faster "
                "wakes it, the gate goes or the friction drops; the reference only")


def sleep_rule(scene, rmin: float, dt: float) -> SleepRule:
    """The scene's sleeping rule for grains of smallest radius ``rmin`` (m) stepped at ``dt`` (s)."""
    g = math.hypot(*scene.gravity)
    speed = SLEEP_SPEED * math.sqrt(2.0 * g * REST_HOP * rmin) if g > 0 else 0.0
    accel = SLEEP_ACCEL * g
    steps = max(SLEEP_STEPS_MIN, int(math.ceil(speed / (accel * dt)))) if accel > 0 else SLEEP_STEPS_MIN
    return SleepRule(speed=speed, accel=accel, steps=steps)


class RestWatch:
    """The rule applied check by check (the reference and, replayed from their series, the other engines'
    result records). :meth:`check` returns True at the check that ends the run."""

    def __init__(self, rule: RestRule):
        self.rule = rule
        self.peak = 0.0
        self.quiet_since: int | None = None   # step of the first check of the present run of quiet checks
        self.held_by: str | None = None       # what was not yet met at the last check: kinetic | speed | window
        self.last: tuple[int, float, float] | None = None   # (step, kinetic / peak, max speed) at the last check

    def check(self, step: int, kinetic: float, max_speed: float) -> bool:
        """One check after ``step`` steps: kinetic energy (J) and the fastest grain's speed (m/s)."""
        rule = self.rule
        if step <= rule.after_step:
            return False
        self.peak = max(self.peak, kinetic)
        ratio = kinetic / self.peak if self.peak > 0 else math.inf
        self.last = (step, ratio, max_speed)
        if not rule.on:
            return False
        if not (self.peak > 0 and kinetic < rule.fraction * self.peak):
            self.held_by, self.quiet_since = "kinetic", None
            return False
        if not max_speed < rule.speed:
            self.held_by, self.quiet_since = "speed", None
            return False
        if self.quiet_since is None:
            self.quiet_since = step
        if step - self.quiet_since >= rule.window_steps:
            self.held_by = None
            return True
        self.held_by = "window"
        return False

    HELD = ("kinetic", "speed", "window")

    def state(self) -> dict:
        """What :meth:`restore` continues from (JSON numbers or null; an infinite ratio as null)."""
        step, ratio, speed = self.last if self.last is not None else (None, None, None)
        held = None if self.held_by is None else self.HELD.index(self.held_by)
        return {"peak": self.peak, "quiet_since": self.quiet_since, "held_by": held, "last_step": step,
                "last_ratio": ratio if ratio is None or math.isfinite(ratio) else None,
                "last_speed": speed if speed is None or math.isfinite(speed) else None}

    def restore(self, state: dict):
        """Continue from :meth:`state`; ValueError when it is not one."""
        def whole(v):
            return v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 0)

        held, peak = state.get("held_by"), state.get("peak")
        if (not isinstance(peak, (int, float)) or isinstance(peak, bool) or not math.isfinite(peak) or peak < 0
                or not whole(state.get("quiet_since")) or not whole(state.get("last_step"))
                or not (held is None or (whole(held) and held < len(self.HELD)))):
            raise ValueError("its rest watch is not runout's")
        self.peak = float(peak)
        self.quiet_since = state["quiet_since"]
        self.held_by = None if held is None else self.HELD[held]
        if state["last_step"] is None:
            self.last = None
        else:
            ratio, speed = state.get("last_ratio"), state.get("last_speed")
            self.last = (state["last_step"], math.inf if ratio is None else float(ratio),
                         math.inf if speed is None else float(speed))

    def record(self, dt: float, stop: str) -> dict:
        """result.json's ``rest``: the rule, and which part of it ended the run (at_rest) or held it."""
        rec = self.rule.as_dict()
        rec["quiet_since"] = None if self.quiet_since is None else self.quiet_since * dt
        if self.last is not None:
            step, ratio, speed = self.last
            rec["last_check"] = {"t": step * dt, "kinetic_over_peak": ratio if math.isfinite(ratio) else None,
                                 "max_speed": speed if math.isfinite(speed) else None}
        if stop == "at_rest":
            rec["ended_by"] = "rest: " + self.rule.words()
        elif self.rule.on:
            rec["held_by"] = {"kinetic": "kinetic energy above the threshold",
                              "speed": "a grain faster than the speed bound",
                              "window": "quiet, but for less than the window",
                              None: "no check after the release"}[self.held_by]
        return rec
