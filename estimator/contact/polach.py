"""Polach's creep-force model with falling friction (Polach, Wear 258 (2005) 992-1000).

Implements, for a single wheel/rail contact without spin,

* the slip-velocity dependent friction coefficient (Polach 2005, eq. 16)::

      mu(w) = mu0 [ (1 - A) exp(-B w) + A ],        w = s V  [m/s]

* the creep force (Polach 1999 / 2005, eqs. 9-13)::

      F = (2 Q mu / pi) [ k_A eps / (1 + (k_A eps)^2) + arctan(k_S eps) ]
      eps = G pi a b c_jj s / (4 Q mu)

  with the combined Kalker coefficient (Polach 2005, eq. 12)
  ``c_jj = sqrt((C11 s_x / s)^2 + (C22 s_y / s)^2)`` and the force split
  ``F_x = -F s_x / s``, ``F_y = -F s_y / s`` (forces oppose the creepages,
  as in Kalker's linear theory ``F = -f xi``);

* parameter sets for dry and wet rail (Polach 2005, Table 2, as quoted in
  reference-values.md), the linear interpolation between them used by other
  codes (valid only between wet and dry, 0.30 <= mu0 <= 0.55), and a
  *low-adhesion family* below wet rail.

The low-adhesion family (not published)
--------------------------------------
For ``mu0 < 0.30`` no published set exists.  Here ``A`` and ``B`` keep their
wet-rail values and the reduction factors are those of wet rail times an
explicit, adjustable ``slope_factor`` (0 < slope_factor <= 1)::

      k_A = 0.30 * slope_factor,   k_S = 0.10 * slope_factor

``slope_factor`` is the ratio of the initial creep slope to that of wet rail.
Its default is ``mu0 / 0.30`` ("self-similar" contamination: the creepage at
which the force saturates stays that of wet rail, so the slope falls in
proportion to mu0).  This is an *assumption*; it is what makes the vehicle
dynamics change with mu, and callers can and should vary it.

Two ways to vary it:

* a constant ``slope_factor`` for every ``mu0 < 0.30`` (e.g. 0.5).  This is
  *discontinuous* at wet rail: 1.0 x wet at 0.30, ``slope_factor`` x wet just
  below it, so a rail at 0.29 gets the slope of a contaminated one;
* a ``slope_exponent`` p, the power-law family that contains the default and is
  continuous at wet rail (:func:`low_slope_factor`)::

      slope_factor = (mu0 / 0.30) ** p,   0 <= p <= 2

  p = 1 is the default (self-similar), p = 0 keeps wet rail's slope at every mu0
  (a contaminant that lowers only the friction limit, the classical Carter /
  Kalker picture in which the initial slope is elastic), and p = 0.5 -- the
  geometric (log) midpoint of those two limits -- is the "mild, continuous"
  assumption: the slope falls as sqrt(mu0), 0.41 x wet at 0.05, 0.95 x wet at
  0.27.  Polach's own dry -> wet sets fall more steeply than the default
  (slope 0.70 -> 0.20 of Kalker for mu0 0.55 -> 0.30, i.e. p ~ 2), hence the
  upper limit.

The initial slope of Polach's formula is ``dF/ds|_0 = (k_A + k_S)/2 * G a b c_jj``,
i.e. ``(k_A + k_S)/2`` times Kalker's linear value
(:func:`initial_slope_ratio`): dry 0.70, wet 0.20.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: mu0 of Polach's dry set (Table 2) [-].
MU0_DRY = 0.55
#: mu0 of Polach's wet set (Table 2) [-].
MU0_WET = 0.30


@dataclass(frozen=True)
class PolachParams:
    """Parameters of Polach's creep-force model.

    Attributes
    ----------
    mu0 : float
        Friction coefficient at zero slip velocity [-] (the project's mu).
    A : float
        Ratio of the limit friction at infinite slip velocity to mu0 [-].
    B : float
        Exponential decrease rate of friction with slip velocity [s/m].
    k_A : float
        Reduction factor of the initial slope in the area of adhesion [-].
    k_S : float
        Reduction factor in the area of slip [-] (k_S <= k_A).
    name : str
        Label of the condition.
    """

    mu0: float
    A: float
    B: float
    k_A: float
    k_S: float
    name: str = ""

    def __post_init__(self) -> None:
        for field_name in ("mu0", "k_A", "k_S"):
            value = getattr(self, field_name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{field_name} must be positive, got {value!r}")
        if not (0.0 <= self.A <= 1.0):
            raise ValueError(f"A must lie in [0, 1], got {self.A!r}")
        if not (math.isfinite(self.B) and self.B >= 0):
            raise ValueError(f"B must be non-negative, got {self.B!r}")


#: Dry rail, Polach 2005 Table 2 (as quoted in reference-values.md).
DRY = PolachParams(mu0=MU0_DRY, A=0.40, B=0.60, k_A=1.00, k_S=0.40, name="dry")
#: Wet rail, Polach 2005 Table 2 (as quoted in reference-values.md).
WET = PolachParams(mu0=MU0_WET, A=0.40, B=0.20, k_A=0.30, k_S=0.10, name="wet")


def interpolated(mu0: float) -> PolachParams:
    """Linear fit between wet and dry: A = 0.4, B = 1.6 mu0 - 0.28, k_A = 2.8 mu0 - 0.54,
    k_S = 1.2 mu0 - 0.26 (passes through Polach's wet set at 0.30 and dry set at 0.55).

    Parameters
    ----------
    mu0 : float
        Friction coefficient, 0.30 <= mu0 <= 0.55 [-].

    Raises
    ------
    ValueError
        Outside [0.30, 0.55]: the fit must not be extrapolated (below ~0.2 it
        gives negative k_A, k_S, B).
    """
    if not (MU0_WET - 1e-12 <= mu0 <= MU0_DRY + 1e-12):
        raise ValueError(
            f"the wet-dry fit is valid only for {MU0_WET} <= mu0 <= {MU0_DRY}, got {mu0!r}"
        )
    return PolachParams(
        mu0=mu0,
        A=0.4,
        B=1.6 * mu0 - 0.28,
        k_A=2.8 * mu0 - 0.54,
        k_S=1.2 * mu0 - 0.26,
        name=f"fit mu0={mu0:.3g}",
    )


def default_low_slope_factor(mu0: float) -> float:
    """Default slope factor (relative to wet rail) below wet rail: ``mu0 / 0.30``.

    An assumption (see module docstring), clipped to (0, 1].
    """
    return float(min(1.0, mu0 / MU0_WET))


#: Exponent p of the default low-adhesion slope rule ``(mu0 / 0.30) ** p`` [-].
DEFAULT_SLOPE_EXPONENT = 1.0
#: Exponent of the "mild, continuous" rule: slope ~ sqrt(mu0) below wet rail [-].
MILD_SLOPE_EXPONENT = 0.5
#: Allowed range of the slope exponent [-] (0: wet rail's slope at every mu0; 2: about
#: the fall of Polach's own dry -> wet sets).
SLOPE_EXPONENT_RANGE = (0.0, 2.0)


def check_slope_exponent(slope_exponent: float) -> float:
    """The exponent as a float, or ``ValueError`` outside :data:`SLOPE_EXPONENT_RANGE` (or not finite)."""
    p = float(slope_exponent)
    lo, hi = SLOPE_EXPONENT_RANGE
    if not (math.isfinite(p) and lo <= p <= hi):
        raise ValueError(f"slope_exponent must lie in [{lo:g}, {hi:g}], got {slope_exponent!r}")
    return p


def low_slope_factor(mu0: float, slope_exponent: float | None = None) -> float:
    """Slope factor below wet rail from the power-law rule ``(mu0 / 0.30) ** p``.

    Continuous at wet rail for every p (1 at ``mu0 = 0.30``) and monotone in
    mu0: the lower the friction, the lower (p > 0) or equal (p = 0) the slope.
    The creepage at which the force saturates scales as
    ``mu0 / slope ~ mu0 ** (1 - p)``: constant for p = 1 (self-similar, the
    default), falling with mu0 for p < 1 (a contaminant that lowers the
    friction limit more than the tangential stiffness of the contact).

    Parameters
    ----------
    mu0 : float
        Friction coefficient, 0 < mu0 [-] (clipped to 1 at and above 0.30).
    slope_exponent : float, optional
        p, 0 <= p <= 2 [-].  ``None`` (or 1): :func:`default_low_slope_factor`,
        bit for bit.  :data:`MILD_SLOPE_EXPONENT` (0.5): the mild, continuous
        assumption (0.41 x wet at 0.05, 0.95 x wet at 0.27).

    Returns
    -------
    float
        Initial creep slope relative to wet rail, in (0, 1] [-].

    Raises
    ------
    ValueError
        Exponent outside [0, 2] or not finite; mu0 not positive.
    """
    if not mu0 > 0.0:
        raise ValueError(f"mu0 must be positive, got {mu0!r}")
    if slope_exponent is None:
        return default_low_slope_factor(mu0)
    p = check_slope_exponent(slope_exponent)
    if p == DEFAULT_SLOPE_EXPONENT:
        return default_low_slope_factor(mu0)
    return float(min(1.0, (mu0 / MU0_WET) ** p))


def low_adhesion(mu0: float, slope_factor: float | None = None, slope_exponent: float | None = None) -> PolachParams:
    """Low-adhesion (wet-leaf, contaminated) set below wet rail.

    ``A, B`` of wet rail; ``k_A = 0.30 * slope_factor``, ``k_S = 0.10 * slope_factor``.

    Parameters
    ----------
    mu0 : float
        Friction coefficient, 0 < mu0 <= 0.30 [-].
    slope_factor : float, optional
        Initial creep slope relative to wet rail, 0 < slope_factor <= 1 [-],
        the same for every mu0 (discontinuous at wet rail unless 1).
        Default :func:`low_slope_factor` with ``slope_exponent``.
    slope_exponent : float, optional
        p of the rule ``slope_factor = (mu0 / 0.30) ** p``, 0 <= p <= 2 [-]
        (see :func:`low_slope_factor`); ``None``: p = 1 (``mu0 / 0.30``).
        Exclusive with ``slope_factor``.
    """
    if not (0.0 < mu0 <= MU0_WET + 1e-12):
        raise ValueError(f"low_adhesion needs 0 < mu0 <= {MU0_WET}, got {mu0!r}")
    if slope_factor is not None and slope_exponent is not None:
        raise ValueError("give slope_factor (a constant) or slope_exponent (a rule in mu0), not both")
    sf = low_slope_factor(mu0, slope_exponent) if slope_factor is None else float(slope_factor)
    if not (0.0 < sf <= 1.0):
        raise ValueError(f"slope_factor must lie in (0, 1], got {slope_factor!r}")
    return PolachParams(
        mu0=mu0,
        A=WET.A,
        B=WET.B,
        k_A=WET.k_A * sf,
        k_S=WET.k_S * sf,
        name=f"low mu0={mu0:.3g} slope={sf:.3g}xwet",
    )


def params_for_mu(mu0: float, slope_factor: float | None = None, slope_exponent: float | None = None) -> PolachParams:
    """Parameter set for any mu0: low family below wet, the fit from wet to dry,
    dry reduction factors above dry.

    Parameters
    ----------
    mu0 : float
        Friction coefficient [-].
    slope_factor, slope_exponent : float, optional
        The low-adhesion slope assumption, only used below wet rail (see
        :func:`low_adhesion`); at most one of them.  The exponent is checked at every mu0.
    """
    if slope_factor is not None and slope_exponent is not None:
        raise ValueError("give slope_factor (a constant) or slope_exponent (a rule in mu0), not both")
    if slope_exponent is not None:
        check_slope_exponent(slope_exponent)
    if mu0 < MU0_WET:
        return low_adhesion(mu0, slope_factor, slope_exponent)
    if mu0 <= MU0_DRY:
        return interpolated(mu0)
    return PolachParams(mu0=mu0, A=DRY.A, B=DRY.B, k_A=DRY.k_A, k_S=DRY.k_S, name=f"dry mu0={mu0:.3g}")


def initial_slope_ratio(params: PolachParams) -> float:
    """Initial creep slope of Polach's curve relative to Kalker's linear theory.

    From the small-``eps`` expansion of the force formula,
    ``F ~ (2 Q mu / pi)(k_A + k_S) eps = (k_A + k_S)/2 * G a b c_jj s``.

    Returns
    -------
    float
        ``(k_A + k_S) / 2`` [-].
    """
    return 0.5 * (params.k_A + params.k_S)


def friction_coefficient(params: PolachParams, slip_velocity):
    """Friction coefficient falling with slip velocity (Polach 2005, eq. 16).

    Parameters
    ----------
    params : PolachParams
    slip_velocity : float or array_like
        Magnitude of the slip velocity ``w = s V`` [m/s].

    Returns
    -------
    float or ndarray
        ``mu0 [(1 - A) exp(-B |w|) + A]`` [-].
    """
    w = np.abs(np.asarray(slip_velocity, dtype=float))
    out = params.mu0 * ((1.0 - params.A) * np.exp(-params.B * w) + params.A)
    return float(out) if out.ndim == 0 else out


def force_magnitude(eps, mu, wheel_load, k_A: float, k_S: float):
    """Polach's resultant creep force for a given non-dimensional gradient.

    ``F = (2 Q mu / pi) [k_A eps / (1 + (k_A eps)^2) + arctan(k_S eps)]``
    (Polach 2005, eq. 13).

    Parameters
    ----------
    eps : float or array_like
        Gradient of tangential stress ``eps >= 0`` [-].
    mu : float or array_like
        Friction coefficient [-].
    wheel_load : float or array_like
        Normal load ``Q`` [N].
    k_A, k_S : float
        Reduction factors [-].

    Returns
    -------
    float or ndarray
        Force magnitude [N].
    """
    eps = np.asarray(eps, dtype=float)
    ka = k_A * eps
    out = 2.0 * np.asarray(wheel_load) * np.asarray(mu) / np.pi * (ka / (1.0 + ka * ka) + np.arctan(k_S * eps))
    return float(out) if out.ndim == 0 else out


def creep_forces(
    params: PolachParams,
    sx,
    sy,
    speed,
    wheel_load,
    a: float,
    b: float,
    c11: float,
    c22: float,
    shear_modulus: float = 8.0e10,
):
    """Longitudinal and lateral creep forces of one contact (Polach 2005, no spin).

    Parameters
    ----------
    params : PolachParams
        Friction condition.
    sx, sy : float or array_like
        Longitudinal and lateral creepages [-].
    speed : float
        Rolling speed ``V`` [m/s] (slip velocity ``w = s V``).
    wheel_load : float or array_like
        Normal load ``Q`` [N].
    a, b : float
        Contact semi-axes (longitudinal, lateral) [m].
    c11, c22 : float
        Kalker coefficients [-].
    shear_modulus : float
        ``G`` [Pa].

    Returns
    -------
    (Fx, Fy) : floats or ndarrays
        Creep forces on the wheel [N], opposing the creepages.
    """
    sx = np.asarray(sx, dtype=float)
    sy = np.asarray(sy, dtype=float)
    q = np.asarray(wheel_load, dtype=float)
    s = np.hypot(sx, sy)
    safe = np.where(s > 0.0, s, 1.0)
    ux = np.where(s > 0.0, sx / safe, 0.0)
    uy = np.where(s > 0.0, sy / safe, 0.0)
    cjj = np.hypot(c11 * ux, c22 * uy)
    mu = friction_coefficient(params, s * speed)
    eps = shear_modulus * np.pi * a * b * cjj * s / (4.0 * q * mu)
    f = force_magnitude(eps, mu, q, params.k_A, params.k_S)
    fx, fy = -f * ux, -f * uy
    if fx.ndim == 0:
        return float(fx), float(fy)
    return fx, fy
