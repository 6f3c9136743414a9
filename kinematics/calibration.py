"""Identify the arm's geometry from laser-tracker points: what the data can tell, then the fit.

The data are N poses ``x_i`` (joints rad, stage m) and the tracker's reading ``m_i`` of the
stage end point at each (tracker frame, m), with per-coordinate standard uncertainty
``u_i`` (from the tracker's MPE, ``kinematics.tracker_compare``). The unknowns are a chosen
set of model deviations ``delta`` (names of ``kinematics.parameters``, SI units) and the
tracker-to-base transform ``p_base = R m + t``, always estimated with them: the tracker
stands wherever it was put. The weighted residual of pose i is

    e_i = (R m_i + t - p(x_i, delta)) / u_i                                 (3 values)

with ``R = exp([w]x) R0`` and ``t = t0 + dt`` about a starting registration (R0, t0), so
the rotation has three unconstrained coordinates ``w`` (a rotation vector in base axes).

1. *Identifiability.* The columns of the stacked Jacobian ``A = d e / d(delta, w, dt)``
   are scaled to unit length (so units do not matter) and decomposed, ``A D = U S V^T``
   (Hollerbach and Wampler, "The calibration index and taxonomy for robot kinematic
   calibration methods", IJRR 15(6), 1996). A small singular value is a combination of
   parameters the poses do not tell apart. Parameters are taken one at a time and kept
   while the condition number ``s_max / s_min`` of the kept columns stays within
   ``max_condition``; the others are fixed at their nominal values and named, with the
   kept ones that mimic them. Some pairs can never be separated from end-point positions (the
   joint-1 offset and the tracker's rotation about the base z axis; d1 and the tracker's
   height; d2, d3, d4 along the parallel axes 2-3-4; the joint-6 offset and a mounting
   rotation about the flange axis); others only by poses that excite them.
2. *Fit.* Levenberg-Marquardt (``scipy.optimize.least_squares``) of the free parameters
   and the transform from delta = 0 and the rigid registration of the nominal model.
3. *Uncertainty.* ``C = s^2 (A^T A)^-1`` at the solution (JCGM 100 applied to a
   least-squares estimate; Bjorck, *Numerical methods for least squares problems*,
   1.1.4). With the weights ``1 / u_i`` the tracker's stated uncertainty gives s = 1; the
   residuals give ``s^2 = |e|^2 / (3N - p)``, the variance factor. The larger of the two
   is used by default: a variance factor above 1 says the model misses something the
   tracker does not explain, and the uncertainty must grow with it; one below 1 does not
   justify claiming a better tracker than its data sheet.
4. *Outliers.* The normalised residual of a coordinate is ``e_ij / (s sqrt(1 - h_jj))``
   with ``h`` the diagonal of the hat matrix ``A (A^T A)^-1 A^T`` (Baarda's w-test); a
   pose with one above 4 is named.

Pose planning uses the same Jacobian: the D-optimal choice maximises ``log det(A^T A)``
over candidate poses (Atkinson and Donev, *Optimum experimental designs*, 1992), and the
observability index ``O1 = (s_1 ... s_p)^(1/p) / sqrt(m)`` (Borm and Menq, IJRR 10(1),
1991) is reported with it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kinematics import parameters as params
from kinematics.model import AugmentedRobot
from kinematics.registration import RigidTransform, register_points
from kinematics.statistics import chi2_k, clopper_pearson

PARAMETER_SETS: dict[str, tuple[str, ...]] = {
    "offsets": tuple(f"theta{i}" for i in range(1, 7)),
    "geometry": tuple(f"{p}{i}" for p in ("d", "a", "alpha") for i in range(1, 7))
    + ("beta2", "beta3"),
    "mounting": ("mount_x", "mount_y", "mount_z", "mount_rx", "mount_ry", "mount_rz"),
    "stage": ("square_xy", "square_xz", "square_yz", "scale_x", "scale_y", "scale_z"),
}
"""The parameter sets ``--params`` accepts by name (any model name is accepted too)."""

TRACKER_NAMES: tuple[str, ...] = (
    "tracker_rx",
    "tracker_ry",
    "tracker_rz",
    "tracker_x",
    "tracker_y",
    "tracker_z",
)
"""The tracker-to-base unknowns: rotation vector (rad, base axes) and translation (m)."""

# Beyond 1e4 a direction is resolved 1e4 times worse than the best one (in unit-column
# scaling): 1 um on the best-known combination becomes 1 cm on it, no information.
DEFAULT_MAX_CONDITION = 1e4
# A column this much shorter than the longest does not move the end point at all.
ZERO_COLUMN = 1e-12
# A parameter sharing at least this fraction of the largest component of a singular
# vector is named among those it cannot be told from.
SHARE_NAMED = 0.2
OUTLIER_THRESHOLD = 4.0
SIGMA_SOURCES: tuple[str, ...] = ("larger", "tracker", "residuals")
K2_95_3D = chi2_k(0.95, 3) ** 2


def parameter_set(spec: Sequence[str]) -> tuple[str, ...]:
    """Return the model parameter names of ``spec``: set names and single names, in order.

    Args:
        spec: Items such as ``"offsets"``, ``"geometry"``, ``"mounting"``, ``"stage"`` or a
            single model name (``"a2"``); repeated names count once.

    Raises:
        ValueError: An unknown item, or a reading (q, s, quant), which is not geometry.
    """
    names: list[str] = []
    for item in spec:
        item = item.strip()
        if item in PARAMETER_SETS:
            expanded: tuple[str, ...] = PARAMETER_SETS[item]
        elif item in params.MODEL_NAMES and item != "dT":
            expanded = (item,)
        else:
            raise ValueError(
                f"unknown parameter set or name {item!r}; valid: {', '.join(PARAMETER_SETS)} "
                "or a model parameter such as a2, theta3, mount_rz"
            )
        names += [n for n in expanded if n not in names]
    if not names:
        raise ValueError("the parameter set is empty; give e.g. offsets,geometry,mounting")
    return tuple(names)


# --- rotation vectors ---------------------------------------------------------------------


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return shape (..., 3, 3): ``[v]x`` with ``[v]x u = v x u`` for v (..., 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rotation_exp(w: ArrayLike) -> NDArray[np.float64]:
    """Return shape (3, 3): ``exp([w]x)`` of a rotation vector w (3,) in rad (Rodrigues)."""
    wv = np.asarray(w, dtype=np.float64)
    angle = float(np.linalg.norm(wv))
    k = _skew(wv)
    if angle < 1e-8:
        # Second-order series: the error is O(angle^3), below rounding here.
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + math.sin(angle) / angle * k + (1 - math.cos(angle)) / angle**2 * k @ k


def rotation_left_jacobian(w: ArrayLike) -> NDArray[np.float64]:
    """Return shape (3, 3): the left Jacobian of SO(3), ``exp(w + dw) = exp(J dw) exp(w)``.

    ``J = I + (1 - cos a) / a^2 [w]x + (a - sin a) / a^3 [w]x^2`` with ``a = |w|``
    (Barfoot, *State estimation for robotics*, 2017, eq. 7.77a).
    """
    wv = np.asarray(w, dtype=np.float64)
    angle = float(np.linalg.norm(wv))
    k = _skew(wv)
    if angle < 1e-8:
        return np.eye(3) + 0.5 * k + k @ k / 6.0
    return (
        np.eye(3)
        + (1 - math.cos(angle)) / angle**2 * k
        + (angle - math.sin(angle)) / angle**3 * k @ k
    )


# --- identifiability ----------------------------------------------------------------------


@dataclass(frozen=True)
class FixedParameter:
    """A parameter held at its nominal value because the data cannot determine it.

    Attributes:
        name: The parameter.
        reason: Why, naming the parameters it cannot be told from.
    """

    name: str
    reason: str


@dataclass(frozen=True)
class Identifiability:
    """What the poses can tell about a set of parameters.

    Attributes:
        names: The candidate names, columns of the Jacobian analysed.
        singular_values_all: Singular values of the column-scaled Jacobian of every
            candidate, largest first (unitless).
        free: The names kept, in the order of ``names``.
        fixed: The names fixed, with reasons, in the order they were fixed.
        singular_values: Those of the kept columns, largest first.
        condition_number: ``s_max / s_min`` of the kept columns.
        observability_index: ``O1 = (s_1 ... s_p)^(1/p) / sqrt(m)`` of the kept columns
            (Borm and Menq 1991; m the number of rows).
    """

    names: tuple[str, ...]
    singular_values_all: NDArray[np.float64]
    free: tuple[str, ...]
    fixed: tuple[FixedParameter, ...]
    singular_values: NDArray[np.float64]
    condition_number: float
    observability_index: float


def _unit_columns(a: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return (A D, the column norms) with D = diag(1 / norm); zero columns stay zero."""
    norms = np.linalg.norm(a, axis=0)
    return a / np.where(norms > 0.0, norms, 1.0), norms


def _condition(scaled: NDArray[np.float64]) -> float:
    s = np.linalg.svd(scaled, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0.0 else math.inf


def _dependency_reason(
    scaled: NDArray[np.float64], keep: Sequence[int], column: int, names: Sequence[str]
) -> str:
    """Return why ``column`` is fixed: the kept parameters whose motion mimics its own."""
    basis = scaled[:, list(keep)]
    coef = np.linalg.lstsq(basis, scaled[:, column], rcond=None)[0]
    unexplained = float(np.linalg.norm(scaled[:, column] - basis @ coef))
    share = np.abs(coef) / max(float(np.abs(coef).max()), 1e-300)
    mimics = [names[keep[i]] for i in np.argsort(-share) if share[i] >= SHARE_NAMED]
    return (
        f"not separable from {', '.join(mimics)} at these poses: together they move the "
        f"end point as it does (unexplained share {unexplained:.1g}, condition number "
        f"with it {_condition(scaled[:, [*keep, column]]):.3g})"
    )


def _analysed(
    names: tuple[str, ...],
    s_all: NDArray[np.float64],
    free: list[str],
    fixed: list[FixedParameter],
    scaled: NDArray[np.float64],
) -> Identifiability:
    s = np.asarray(np.linalg.svd(scaled, compute_uv=False), dtype=np.float64)
    rows, p = scaled.shape
    positive = s[s > 0.0]
    o1 = float(np.exp(np.log(positive).mean()) / math.sqrt(rows)) if positive.size == p else 0.0
    return Identifiability(
        names=names,
        singular_values_all=s_all,
        free=tuple(free),
        fixed=tuple(fixed),
        singular_values=s,
        condition_number=float(s[0] / s[-1]) if s[-1] > 0.0 else math.inf,
        observability_index=o1,
    )


def analyse_identifiability(
    jacobian: ArrayLike,
    names: Sequence[str],
    protected: Sequence[str] = (),
    max_condition: float = DEFAULT_MAX_CONDITION,
) -> Identifiability:
    """Return which parameters a Jacobian determines, and why the others are fixed.

    The protected columns are taken first, then the others from the last name to the
    first: a column is kept when the kept set stays within ``max_condition`` with it,
    and fixed otherwise, its reason naming the kept parameters that mimic it (a least-
    squares fit of its unit column on theirs). The order decides which member of an
    inseparable group stays: the stage mounting before link 6's DH parameters it
    duplicates, d4 before d3 and d2 along the parallel axes, the tracker before theta1
    and d1.

    Args:
        jacobian: Shape (m, p), the (weighted) identification Jacobian, one column per
            name, in any units.
        names: The p column names.
        protected: Names never fixed (the tracker transform, always estimated).
        max_condition: Largest condition number of the unit-column Jacobian accepted, > 1.

    Raises:
        ValueError: A shape mismatch, non-finite entries, or a protected set that is
            itself not identifiable.
    """
    a = np.asarray(jacobian, dtype=np.float64)
    names = tuple(names)
    if a.ndim != 2 or a.shape[1] != len(names):
        raise ValueError(f"jacobian must have shape (m, {len(names)}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("the identification Jacobian has non-finite entries")
    if not (math.isfinite(max_condition) and max_condition > 1.0):
        raise ValueError(f"max_condition must be a finite number > 1, got {max_condition}")
    scaled, norms = _unit_columns(a)
    s_all = np.asarray(np.linalg.svd(scaled, compute_uv=False), dtype=np.float64)
    first = [j for j, n in enumerate(names) if n in protected]
    order = first + [j for j in reversed(range(len(names))) if names[j] not in protected]
    keep: list[int] = []
    fixed: list[FixedParameter] = []
    for j in order:
        if norms[j] <= ZERO_COLUMN * norms.max():
            fixed.append(FixedParameter(names[j], "does not move the end point at these poses"))
        elif _condition(scaled[:, [*keep, j]]) <= max_condition:
            keep.append(j)
        elif names[j] in protected:
            raise ValueError(
                f"{', '.join(protected)} cannot be determined from these points; "
                "measure poses that span a volume"
            )
        else:
            fixed.append(FixedParameter(names[j], _dependency_reason(scaled, keep, j, names)))
    keep.sort()
    return _analysed(names, s_all, [names[j] for j in keep], fixed, scaled[:, keep])


# --- the model of the residuals -----------------------------------------------------------


@dataclass(frozen=True)
class CalibrationData:
    """Measured end points with the poses they were measured at.

    Attributes:
        poses: Shape (N, 9), joint readings (rad) and stage displacements (m).
        points_tracker_m: Shape (N, 3), tracker readings in the tracker frame (m).
        u_m: Shape (N,), per-coordinate standard uncertainty of each reading (m), > 0.
        ids: N pose names (for messages and the report).
    """

    poses: NDArray[np.float64]
    points_tracker_m: NDArray[np.float64]
    u_m: NDArray[np.float64]
    ids: tuple[str, ...]

    def __post_init__(self) -> None:
        poses = np.asarray(self.poses, dtype=np.float64)
        pts = np.asarray(self.points_tracker_m, dtype=np.float64)
        u = np.asarray(self.u_m, dtype=np.float64)
        n = pts.shape[0] if pts.ndim == 2 else -1
        if poses.shape != (n, 9) or pts.shape != (n, 3) or u.shape != (n,):
            raise ValueError(
                f"need poses (N, 9), points (N, 3) and u (N,), got {poses.shape}, "
                f"{pts.shape}, {u.shape}"
            )
        if not (np.all(np.isfinite(poses)) and np.all(np.isfinite(pts))):
            raise ValueError("poses and points must be finite")
        if not np.all(np.isfinite(u) & (u > 0.0)):
            raise ValueError(f"u_m must be positive and finite, got minimum {u.min()}")
        if len(self.ids) != n:
            raise ValueError(f"ids must have {n} entries, got {len(self.ids)}")
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "points_tracker_m", pts)
        object.__setattr__(self, "u_m", u)
        object.__setattr__(self, "ids", tuple(self.ids))

    @property
    def count(self) -> int:
        """Return the number of poses N."""
        return int(self.poses.shape[0])

    def subset(self, index: ArrayLike) -> CalibrationData:
        """Return the poses at ``index`` (an integer array or a boolean mask)."""
        idx = np.arange(self.count)[np.asarray(index)]
        return CalibrationData(
            self.poses[idx],
            self.points_tracker_m[idx],
            self.u_m[idx],
            tuple(self.ids[i] for i in idx),
        )


def model_vectors(
    poses: NDArray[np.float64], names: Sequence[str], values: ArrayLike
) -> NDArray[np.float64]:
    """Return shape (N, 54): parameter vectors of poses (N, 9) with named deviations (SI)."""
    x = np.zeros((poses.shape[0], params.N_PARAMETERS))
    x[:, :9] = poses
    if len(names):
        x[:, params.indices(names)] += np.asarray(values, dtype=np.float64)
    return x


@dataclass(frozen=True)
class _Problem:
    """The weighted residuals and their Jacobian for one set of free parameters."""

    robot: AugmentedRobot
    data: CalibrationData
    names: tuple[str, ...]
    start: RigidTransform
    cte_per_k: float

    def transform(self, z: NDArray[np.float64]) -> RigidTransform:
        k = len(self.names)
        rotation = rotation_exp(z[k : k + 3]) @ self.start.rotation
        return RigidTransform(rotation, self.start.translation_m + z[k + 3 : k + 6])

    def errors(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Return shape (N, 3): ``R m + t - p`` in the base frame (m, unweighted)."""
        x = model_vectors(self.data.poses, self.names, z[: len(self.names)])
        p = params.end_position(self.robot, x, self.cte_per_k)
        return self.transform(z).apply(self.data.points_tracker_m) - p

    def residuals(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        return (self.errors(z) / self.data.u_m[:, None]).ravel()

    def error_jacobian(self, z: NDArray[np.float64], design: bool = False) -> NDArray[np.float64]:
        """Return shape (N, 3, k + 6): d(R m + t - p) / d z.

        With ``design`` the rotated readings ``R m`` are replaced by what an exact model
        predicts, ``p - t``: the Jacobian of the poses alone. Millimetres of model error
        in the readings would otherwise turn exact dependencies (a joint-1 offset against
        the tracker's rotation about z) into merely weak ones.
        """
        k = len(self.names)
        x = model_vectors(self.data.poses, self.names, z[:k])
        out = np.empty((self.data.count, 3, k + 6))
        out[:, :, :k] = -params.position_jacobian(self.robot, x, self.names, self.cte_per_k)
        transform = self.transform(z)
        if design:
            p = params.end_position(self.robot, x, self.cte_per_k)
            rotated = p - transform.translation_m
        else:
            rotated = self.data.points_tracker_m @ transform.rotation.T
        out[:, :, k : k + 3] = -_skew(rotated) @ rotation_left_jacobian(z[k : k + 3])
        out[:, :, k + 3 :] = np.eye(3)
        return out

    def jacobian(self, z: NDArray[np.float64], design: bool = False) -> NDArray[np.float64]:
        a = self.error_jacobian(z, design) / self.data.u_m[:, None, None]
        return a.reshape(-1, a.shape[-1])


# --- the fit ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationFit:
    """Identified deviations, the tracker transform and what they leave unexplained.

    Attributes:
        names: The identified (free) parameters, in the order of the arrays.
        values: Shape (k,), their estimates (SI: rad, m).
        covariance: Shape (k + 6, k + 6), of ``values`` then the tracker unknowns
            (``TRACKER_NAMES``: rotation vector rad, translation m), SI.
        std: Shape (k,), standard uncertainties of ``values`` (SI).
        correlation: Shape (k, k), their correlation matrix.
        tracker2base: The estimated ``p_base = R p_tracker + t``.
        identifiability: The analysis at the nominal model, with the fixed names.
        residuals_before_m: Shape (N, 3), base frame, nominal model with the tracker
            registered rigidly (what the lab sees without calibration).
        residuals_after_m: Shape (N, 3), after the fit.
        rms_before_m: ``sqrt(mean |r_i|^2)`` before (m).
        rms_after_m: The same after (m).
        variance_factor: ``s = sqrt(|e|^2 / dof)`` of the weighted residuals: the ratio of
            the residual scatter to the tracker's stated uncertainty.
        sigma_scale: The factor applied to the covariance, as ``sigma_source`` chose.
        sigma_source: ``"larger"``, ``"tracker"`` or ``"residuals"``.
        dof: Degrees of freedom ``3N - k - 6``.
        normalised_residuals: Shape (N, 3), ``e_ij / (scale sqrt(1 - h_jj))``.
        outliers: Indices of poses with a normalised residual above 4.
        iterations: Function evaluations of the Levenberg-Marquardt run.
        data: What was fitted.
        estimate: Shape (k + 6,), ``values`` then the tracker unknowns about ``start``,
            the coordinates of ``covariance``.
        start: The rigid registration of the nominal model the tracker unknowns are
            measured from.
    """

    names: tuple[str, ...]
    values: NDArray[np.float64]
    covariance: NDArray[np.float64]
    std: NDArray[np.float64]
    correlation: NDArray[np.float64]
    tracker2base: RigidTransform
    identifiability: Identifiability
    residuals_before_m: NDArray[np.float64]
    residuals_after_m: NDArray[np.float64]
    rms_before_m: float
    rms_after_m: float
    variance_factor: float
    sigma_scale: float
    sigma_source: str
    dof: int
    normalised_residuals: NDArray[np.float64]
    outliers: tuple[int, ...]
    iterations: int
    data: CalibrationData
    estimate: NDArray[np.float64]
    start: RigidTransform

    def deviations(self) -> dict[str, float]:
        """Return name -> identified value (SI), for ``parameters.apply_deviations``."""
        return {n: float(v) for n, v in zip(self.names, self.values, strict=True)}


def _rms(r: NDArray[np.float64]) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", r, r))))


def nominal_registration(
    robot: AugmentedRobot, data: CalibrationData, cte_per_k: float = params.DEFAULT_CTE_PER_K
) -> tuple[RigidTransform, NDArray[np.float64]]:
    """Return the rigid registration of the nominal model and its residuals (N, 3) m.

    Weighted by ``1 / u_i^2`` (``kinematics.registration``).
    """
    p = params.end_position(robot, model_vectors(data.poses, (), ()), cte_per_k)
    reg = register_points(data.points_tracker_m, p, 1.0 / data.u_m**2)
    return reg.tracker2base, reg.residuals_m


def _covariance(
    a: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return ``(A^T A)^-1`` and the hat-matrix diagonal, via the unit-column SVD."""
    scaled, norms = _unit_columns(a)
    u, s, vt = np.linalg.svd(scaled, full_matrices=False)
    inv_scale = 1.0 / norms
    v_s = vt.T / s
    cov = (inv_scale[:, None] * v_s) @ (v_s.T * inv_scale[None, :])
    return cov, np.einsum("ij,ij->i", u, u)


def _sigma_scale(variance_factor: float, source: str) -> float:
    if source == "tracker":
        return 1.0
    if source == "residuals":
        return variance_factor
    return max(1.0, variance_factor)


def fit_calibration(
    robot: AugmentedRobot,
    data: CalibrationData,
    names: Sequence[str],
    *,
    max_condition: float = DEFAULT_MAX_CONDITION,
    sigma_source: str = "larger",
    cte_per_k: float = params.DEFAULT_CTE_PER_K,
) -> CalibrationFit:
    """Identify the named deviations and the tracker transform from measured end points.

    Args:
        robot: The nominal model.
        data: Poses, tracker points and their uncertainties.
        names: Candidate model parameters (``parameter_set``); those the poses cannot
            determine are fixed at zero and reported.
        max_condition: See ``analyse_identifiability``.
        sigma_source: ``"larger"`` (default), ``"tracker"`` or ``"residuals"``: where the
            scale of the covariance comes from (module docstring, item 3).
        cte_per_k: Expansion coefficient (1/K), as in ``kinematics.parameters``.

    Raises:
        ValueError: Too few poses for the free parameters, a degenerate point pattern,
            or an unknown ``sigma_source``.
    """
    if sigma_source not in SIGMA_SOURCES:
        raise ValueError(f"sigma source {sigma_source!r} is unknown; valid: {SIGMA_SOURCES}")
    names = params.check_names(names)
    start, before = nominal_registration(robot, data, cte_per_k)
    candidates = _Problem(robot, data, names, start, cte_per_k)
    ident = analyse_identifiability(
        candidates.jacobian(np.zeros(len(names) + 6), design=True),
        names + TRACKER_NAMES,
        protected=TRACKER_NAMES,
        max_condition=max_condition,
    )
    free = tuple(n for n in ident.free if n not in TRACKER_NAMES)
    k = len(free)
    dof = 3 * data.count - k - 6
    if dof < 1:
        raise ValueError(
            f"{data.count} poses give {3 * data.count} coordinates for {k + 6} unknowns "
            f"({k} parameters and the tracker's 6); measure at least {(k + 9) // 3} poses"
        )
    # Here: scipy.optimize costs about 0.15 s of every process that imports it.
    from scipy.optimize import least_squares

    problem = _Problem(robot, data, free, start, cte_per_k)
    solution = least_squares(
        problem.residuals,
        np.zeros(k + 6),
        jac=problem.jacobian,
        method="lm",
        x_scale="jac",
        xtol=1e-12,
        ftol=1e-12,
    )
    z = solution.x
    weighted = problem.residuals(z)
    variance_factor = float(np.sqrt(weighted @ weighted / dof))
    scale = _sigma_scale(variance_factor, sigma_source)
    cov_unit, hat = _covariance(problem.jacobian(z))
    cov = scale**2 * cov_unit
    std_all = np.sqrt(np.diag(cov))
    normalised = weighted / (scale * np.sqrt(np.clip(1.0 - hat, 1e-12, None)))
    normalised = normalised.reshape(-1, 3)
    worst = np.abs(normalised).max(axis=1)
    after = problem.errors(z)
    return CalibrationFit(
        names=free,
        values=z[:k].copy(),
        covariance=cov,
        std=std_all[:k],
        correlation=cov[:k, :k] / np.outer(std_all[:k], std_all[:k]),
        tracker2base=problem.transform(z),
        identifiability=ident,
        residuals_before_m=before,
        residuals_after_m=after,
        rms_before_m=_rms(before),
        rms_after_m=_rms(after),
        variance_factor=variance_factor,
        sigma_scale=scale,
        sigma_source=sigma_source,
        dof=dof,
        normalised_residuals=normalised,
        outliers=tuple(int(i) for i in np.flatnonzero(worst > OUTLIER_THRESHOLD)),
        iterations=int(solution.nfev),
        data=data,
        estimate=z.copy(),
        start=start,
    )


# --- prediction and coverage on other poses -----------------------------------------------


@dataclass(frozen=True)
class Coverage:
    """Measured points of poses not used in a fit against the fit's predicted 95 % regions.

    Attributes:
        errors_m: Shape (N, 3), ``R m + t - p`` with the fit's model and transform (m).
        covariance_m2: Shape (N, 3, 3), the predicted covariance of each error: the fit's
            parameter and transform covariance propagated, plus the tracker's ``u^2 I``.
        mahalanobis_sq: Shape (N,), ``e^T U^-1 e``.
        inside_95: Shape (N,), ``mahalanobis_sq <= chi2_3(0.95)`` (JCGM 102 7.7).
        fraction_inside_95: Share inside.
        fraction_interval_95: Its Clopper-Pearson 95 % interval.
    """

    errors_m: NDArray[np.float64]
    covariance_m2: NDArray[np.float64]
    mahalanobis_sq: NDArray[np.float64]
    inside_95: NDArray[np.bool_]
    fraction_inside_95: float
    fraction_interval_95: tuple[float, float]


def coverage_from(errors_m: NDArray[np.float64], covariance_m2: NDArray[np.float64]) -> Coverage:
    """Return the coverage of errors (N, 3) m under predicted covariances (N, 3, 3) m^2."""
    whitened = np.linalg.solve(covariance_m2, errors_m[..., None])[..., 0]
    d2 = np.einsum("ni,ni->n", errors_m, whitened)
    inside = d2 <= K2_95_3D
    n, k = int(d2.size), int(inside.sum())
    return Coverage(errors_m, covariance_m2, d2, inside, k / n, clopper_pearson(k, n))


def predict_errors(
    robot: AugmentedRobot,
    fit: CalibrationFit,
    data: CalibrationData,
    cte_per_k: float = params.DEFAULT_CTE_PER_K,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return the errors (N, 3) m of new poses under a fit and their covariance (N, 3, 3).

    The covariance is ``G C G^T + u_i^2 I`` with ``G`` the Jacobian of the error with
    respect to the fit's unknowns: the new readings' noise is independent of the fit's.
    """
    problem = _Problem(robot, data, fit.names, fit.start, cte_per_k)
    g = problem.error_jacobian(fit.estimate)
    cov = g @ fit.covariance @ np.swapaxes(g, 1, 2)
    cov += data.u_m[:, None, None] ** 2 * np.eye(3)
    return problem.errors(fit.estimate), cov


@dataclass(frozen=True)
class CrossValidation:
    """k-fold validation of the nominal and the calibrated model on the same folds.

    Attributes:
        folds: The fold of each pose, shape (N,).
        nominal: Coverage of the nominal model (only the tracker fitted on each
            training part).
        calibrated: Coverage of the model calibrated on each training part.
        fixed: Per fold, the names fixed there.
    """

    folds: NDArray[np.intp]
    nominal: Coverage
    calibrated: Coverage
    fixed: tuple[tuple[str, ...], ...]


def _fold_errors(
    robot: AugmentedRobot,
    data: CalibrationData,
    train: NDArray[np.bool_],
    names: Sequence[str],
    kwargs: dict[str, object],
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[str, ...]]:
    fit = fit_calibration(robot, data.subset(train), names, **kwargs)  # type: ignore[arg-type]
    errors, cov = predict_errors(robot, fit, data.subset(~train))
    return errors, cov, tuple(f.name for f in fit.identifiability.fixed)


def cross_validate(
    robot: AugmentedRobot,
    data: CalibrationData,
    names: Sequence[str],
    folds: int,
    rng: np.random.Generator,
    *,
    max_condition: float = DEFAULT_MAX_CONDITION,
    sigma_source: str = "larger",
) -> CrossValidation:
    """Return k-fold coverage of the nominal and the calibrated model.

    Each pose is predicted once, by fits to the other folds (poses shuffled by ``rng``).

    Raises:
        ValueError: ``folds`` outside [2, N], or a training part too small to fit.
    """
    n = data.count
    if not 2 <= folds <= n:
        raise ValueError(f"folds must be in [2, {n}] (the number of poses), got {folds}")
    fold_of = np.empty(n, dtype=np.intp)
    fold_of[rng.permutation(n)] = np.arange(n) % folds
    shape = (n, 3)
    results = {key: (np.empty(shape), np.empty(shape + (3,))) for key in ("nominal", "calibrated")}
    fixed: list[tuple[str, ...]] = []
    kwargs: dict[str, object] = {"max_condition": max_condition, "sigma_source": sigma_source}
    for f in range(folds):
        test = fold_of == f
        for key, fold_names in (("nominal", ()), ("calibrated", tuple(names))):
            errors, cov, fold_fixed = _fold_errors(robot, data, ~test, fold_names, kwargs)
            results[key][0][test], results[key][1][test] = errors, cov
        fixed.append(fold_fixed)
    return CrossValidation(
        folds=fold_of,
        nominal=coverage_from(*results["nominal"]),
        calibrated=coverage_from(*results["calibrated"]),
        fixed=tuple(fixed),
    )


# --- where to measure ---------------------------------------------------------------------


def design_blocks(
    robot: AugmentedRobot,
    poses: ArrayLike,
    names: Sequence[str],
    tracker2base: RigidTransform,
    u_m: ArrayLike,
    cte_per_k: float = params.DEFAULT_CTE_PER_K,
) -> NDArray[np.float64]:
    """Return shape (N, 3, k + 6): the weighted identification Jacobian of planned poses.

    What ``fit_calibration`` would analyse if the nominal model were exact and the tracker
    stood at ``tracker2base``: columns ``names`` then ``TRACKER_NAMES``, rows divided by
    the readings' standard uncertainties ``u_m`` (N,) in m.
    """
    x = np.asarray(poses, dtype=np.float64)
    p = params.end_position(robot, model_vectors(x, (), ()), cte_per_k)
    u = np.broadcast_to(np.asarray(u_m, dtype=np.float64), (x.shape[0],))
    data = CalibrationData(
        x, tracker2base.inverse().apply(p), u, tuple(str(i) for i in range(x.shape[0]))
    )
    problem = _Problem(robot, data, params.check_names(names), tracker2base, cte_per_k)
    zero = np.zeros(len(problem.names) + 6)
    return problem.error_jacobian(zero, design=True) / u[:, None, None]


def _gains(blocks: NDArray[np.float64], info: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return shape (C,): ``log det(M + A_c^T A_c) - log det(M)`` for every candidate.

    By the matrix determinant lemma, ``log det(I_r + A_c M^-1 A_c^T)``: an r x r
    determinant per candidate instead of a p x p one.
    """
    inner = (blocks @ np.linalg.inv(info)) @ np.swapaxes(blocks, 1, 2)
    inner += np.eye(blocks.shape[1])
    sign, value = np.linalg.slogdet(inner)
    return np.where(sign > 0, value, -np.inf)


def d_optimal_poses(
    blocks: ArrayLike, count: int, rng: np.random.Generator, passes: int = 5
) -> NDArray[np.intp]:
    """Return ``count`` candidate indices maximising ``log det(sum_i A_i^T A_i)``.

    Greedy forward selection, then Fedorov-style exchange passes: each chosen pose in turn
    is swapped for the candidate that raises the determinant most, while one does
    (Atkinson and Donev, *Optimum experimental designs*, 1992, ch. 12).

    Args:
        blocks: Shape (C, r, p), each candidate's (weighted, column-scaled) Jacobian rows.
        count: Poses to choose, in [1, C]; ``count * r >= p`` for a finite determinant.
        rng: Sets the order in which the chosen poses are revisited.
        passes: Exchange passes at most.

    A small ridge (1e-9 of the mean information per candidate) keeps the greedy start
    finite while fewer rows than unknowns are chosen; it does not change which full
    design is best.
    """
    a = np.asarray(blocks, dtype=np.float64)
    if a.ndim != 3 or not 1 <= count <= a.shape[0]:
        raise ValueError(f"need blocks (C, r, p) and 1 <= count <= C, got {a.shape}, {count}")
    n_cand, _, p = a.shape
    info_each = np.einsum("cri,crj->cij", a, a)
    ridge = 1e-9 * float(np.trace(info_each.sum(0))) / (p * n_cand) * np.eye(p)
    chosen: list[int] = []
    info = ridge.copy()
    for _ in range(count):
        gains = _gains(a, info)
        gains[chosen] = -np.inf
        best = int(np.argmax(gains))
        chosen.append(best)
        info += info_each[best]
    for _ in range(passes):
        improved = False
        for slot in rng.permutation(count):
            without = info - info_each[chosen[slot]]
            gains = _gains(a, without)
            gains[[c for i, c in enumerate(chosen) if i != slot]] = -np.inf
            best = int(np.argmax(gains))
            # 1e-9 in log det: a swap must gain more than rounding to count.
            if best != chosen[slot] and gains[best] > gains[chosen[slot]] + 1e-9:
                chosen[slot] = best
                info = without + info_each[best]
                improved = True
        if not improved:
            break
    return np.array(chosen, dtype=np.intp)


def held_out_coverage(
    robot: AugmentedRobot,
    data: CalibrationData,
    names: Sequence[str],
    values: ArrayLike,
    covariance: ArrayLike,
    cte_per_k: float = params.DEFAULT_CTE_PER_K,
) -> Coverage:
    """Return the coverage of a given model (deviations and covariance) on new poses.

    The tracker of the new poses is registered leave-one-out: each pose is predicted
    with the transform fitted to the others, so its own reading does not pull the
    registration towards it. The predicted covariance of pose i is that of the
    registration, plus ``J_i C J_i^T`` of the model's parameters, plus ``u_i^2 I``.

    Args:
        robot: The nominal model.
        data: The new poses, at least 4.
        names: The k deviations of the model (e.g. a calibration's budget).
        values: Shape (k,), their values (SI).
        covariance: Shape (k, k), their covariance (SI).
        cte_per_k: Expansion coefficient (1/K).
    """
    names = params.check_names(names)
    vals = np.asarray(values, dtype=np.float64)
    cov_p = np.asarray(covariance, dtype=np.float64)
    if vals.shape != (len(names),) or cov_p.shape != (len(names), len(names)):
        raise ValueError(f"need {len(names)} values and a square covariance, got {cov_p.shape}")
    if data.count < 4:
        raise ValueError(f"held-out validation needs at least 4 poses, got {data.count}")
    model = params.apply_deviations(robot, dict(zip(names, vals.tolist(), strict=True)))
    x = model_vectors(data.poses, names, vals)
    jac = params.position_jacobian(robot, x, names, cte_per_k)
    errors = np.empty((data.count, 3))
    cov = np.empty((data.count, 3, 3))
    for i in range(data.count):
        e, c = _registered_error(model, data, i, cte_per_k)
        errors[i] = e
        cov[i] = c + jac[i] @ cov_p @ jac[i].T
    return coverage_from(errors, cov)


def _registered_error(
    model: AugmentedRobot, data: CalibrationData, i: int, cte_per_k: float
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Return pose i's error (3,) and covariance (3, 3) with the others registering the tracker.

    The weighted rigid registration (Kabsch) is the least-squares optimum of the six
    tracker unknowns, so its covariance is that of ``fit_calibration`` with no parameter,
    scaled as ``sigma_source="larger"`` does; computed here without the iterations.
    """
    others = data.subset(np.arange(data.count) != i)
    start, _ = nominal_registration(model, others, cte_per_k)
    zero = np.zeros(6)
    train = _Problem(model, others, (), start, cte_per_k)
    weighted = train.residuals(zero)
    scale = max(1.0, float(weighted @ weighted) / (3 * others.count - 6))
    cov_t = scale * _covariance(train.jacobian(zero))[0]
    test = _Problem(model, data.subset([i]), (), start, cte_per_k)
    g = test.error_jacobian(zero)[0]
    return test.errors(zero)[0], g @ cov_t @ g.T + data.u_m[i] ** 2 * np.eye(3)
