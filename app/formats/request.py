"""One analysis request: the settings in user units, the robot model in use, the SI inputs.

The command line and the dashboard both read their controls into an ``AnalysisSettings``
(deg, mm, um, as typed) and turn it into an ``AnalysisRequest`` with ``build_request``:
that is the one place the settings are checked and converted to SI. The request is
immutable and complete (the DH table in use, the seed the Monte Carlo draws from), so the
same object goes to the analysis, the report bundle and the Next steps panel, and
``AnalysisRequest.to_command()`` is the ``augur analyze`` line that reproduces it.

A bad value raises ``FieldError``, which names the field; ``str()`` of it names the
command-line flag, ``FieldError.naming(label)`` puts the dashboard box label in its place.
"""

from __future__ import annotations

import dataclasses
import math
import shlex
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from app.formats.budget import UncertaintyBudget, flags_of
from app.formats.units import DEG_TO_RAD, M_TO_MM, MM_TO_M, UM_TO_M
from kinematics.analysis import MIN_SAMPLES
from kinematics.chain import Chain
from kinematics.inputs import InputModel, make_inputs, scale_groups
from kinematics.lotus import MAX_INPUTS as LOTUS_MAX_INPUTS
from kinematics.model import INPUT_NAMES, N_JOINTS, AugmentedRobot, make_robot
from kinematics.parameters import GROUP_OF, GROUPS
from kinematics.results import METHODS
from kinematics.robots import ROBOT_NAMES

DIST_CHOICES: tuple[str, ...] = ("normal", "uniform", "triangular", "arcsine")
DEFAULT_JOINT_SIGMA_DEG = 0.1  # AksIM accuracy +/-0.1 deg read as a Gaussian sigma (paper 2.1)
DEFAULT_STAGE_SIGMA_UM = 15.0  # X-LSM050A accuracy 15 um (paper 2.2)
# The largest standard uncertainties that still describe an error of a positioned arm or
# stage rather than a different pose: 10 deg on a joint (100 times the encoders' 0.1 deg
# accuracy, and far past where any method's intervals are meaningful at the tool) and 1 mm
# on a stage axis (about 70 times its 15 um accuracy, 2 % of its 50.8 mm travel).
MAX_JOINT_SIGMA_DEG = 10.0
MAX_STAGE_SIGMA_UM = 1000.0

METHOD_LABELS: dict[str, str] = {
    "linear": "first order (GUM)",
    "second-order": "second order (GUM 5.1.2)",
    "mc": "Monte Carlo (GUM S1)",
    "lotus": "lotus (paper eq. 7-9)",
}
"""What each method is called in the dashboard, its figures and the command line's report."""

SETTINGS_UNITS: dict[str, str] = {
    "joints_deg": "deg",
    "stage_mm": "mm",
    "joint_sigma_deg": "deg",
    "stage_sigma_um": "um",
}

DhSource = Literal["nominal", "controller"]

FLAGS: dict[str, str] = {
    "robot": "--robot",
    "joints_deg": "--joints-deg",
    "stage_mm": "--stage-mm",
    "joint_sigma_deg": "--joint-sigma-deg",
    "stage_sigma_um": "--stage-sigma-um",
    "joint_dist": "--joint-dist",
    "stage_dist": "--stage-dist",
    "method": "--method",
    "samples": "--samples",
    "seed": "--seed",
    "group_scale": "--group-scale",
    "budget": "--budget",
}
"""The ``augur analyze`` flag of each settings field (what a command-line error names)."""


class FieldError(ValueError):
    """A settings value that cannot be analysed, with the field it came from.

    Attributes:
        field: The ``AnalysisSettings`` field name, e.g. ``"joint_sigma_deg"``.
        index: The element of a vector field (0-based), None for a scalar field.
        template: The message with ``{name}`` where the field's name goes.
    """

    def __init__(self, field: str, index: int | None, template: str) -> None:
        self.field = field
        self.index = index
        self.template = template
        super().__init__(self.naming(FLAGS[field]))

    def naming(self, name: str) -> str:
        """Return the message with ``name`` (a flag, a box label) for the field."""
        return self.template.format(name=name)


@dataclass(frozen=True)
class AnalysisSettings:
    """What the user asked for, in user units (unchecked until ``build_request``).

    Attributes:
        robot: Robot model name.
        joints_deg: Six joint angles in deg.
        stage_mm: Three stage displacements in mm.
        joint_sigma_deg: Six joint standard uncertainties in deg.
        stage_sigma_um: Three stage standard uncertainties in um.
        joint_dist: Distribution of the joint errors.
        stage_dist: Distribution of the stage errors.
        method: Propagation method.
        samples: Monte Carlo trials.
        seed: Random seed, None for fresh entropy.
        adaptive: Use the adaptive Monte Carlo procedure (JCGM 101 7.9).
        validate: Check first order against Monte Carlo (JCGM 101 section 8).
        budget_file: The budget file read (``--budget``), None for none.
        file_budget: What it holds.
        flag_budget: The ``--input``/``--correlate``/``--cte-per-k`` flags; they take
            precedence over the file.
        group_scale: ``(group, factor)`` pairs multiplying every standard uncertainty of
            a group of ``kinematics.parameters.GROUPS`` (0 to 10; 1 where not given).
    """

    robot: str = "ur5"
    joints_deg: tuple[float, ...] = (0.0,) * 6
    stage_mm: tuple[float, ...] = (0.0,) * 3
    joint_sigma_deg: tuple[float, ...] = (DEFAULT_JOINT_SIGMA_DEG,) * 6
    stage_sigma_um: tuple[float, ...] = (DEFAULT_STAGE_SIGMA_UM,) * 3
    joint_dist: str = "normal"
    stage_dist: str = "normal"
    method: str = "mc"
    samples: int = 1_000_000
    seed: int | None = None
    adaptive: bool = False
    validate: bool = False
    budget_file: str | None = None
    file_budget: UncertaintyBudget | None = None
    flag_budget: UncertaintyBudget = field(default_factory=UncertaintyBudget)
    group_scale: tuple[tuple[str, float], ...] = ()

    @property
    def budget(self) -> UncertaintyBudget:
        """Return the budget in force: the file, then the flags (before the group scales,
        which ``build_request`` applies to the whole input model, pose inputs included)."""
        if self.file_budget is None:
            return self.flag_budget
        return self.file_budget.merged(self.flag_budget)

    def replace(self, **changes: object) -> AnalysisSettings:
        """Return a copy with some fields changed."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    @property
    def uses_monte_carlo(self) -> bool:
        """Return True when the analysis draws Monte Carlo trials (so the seed matters)."""
        return self.method == "mc" or self.validate

    def check(self) -> None:
        """Raise ``FieldError`` naming the first value no robot can analyse."""
        _check_settings(self, MIN_SAMPLES)

    def to_robot(self) -> AugmentedRobot:
        """Return the nominal augmented robot model (after ``check``)."""
        self.check()
        return make_robot(self.robot)

    def to_inputs(self, robot: AugmentedRobot | None = None) -> InputModel:
        """Return the SI input model, checked against the robot's limits."""
        return build_request(self, robot).inputs

    def to_command(self) -> str:
        """Return the ``augur analyze`` command line of these settings as typed."""
        return command_line(self, self.seed)


def lotus_unavailable_reason(settings: AnalysisSettings) -> str | None:
    """Return why lotus cannot run for ``settings`` (how many inputs are uncertain), or None."""
    # (vectors of the wrong length are _check_vector's to report, not this count's)
    typed = settings.joint_sigma_deg + settings.stage_sigma_um
    sigmas = dict(zip(INPUT_NAMES, typed, strict=False))
    sigmas.update({e.name: e.sigma for e in settings.budget.entries})  # the budget wins
    scale = dict(settings.group_scale)
    count = sum(1 for n, s in sigmas.items() if s > 0 and scale.get(GROUP_OF[n], 1.0) > 0)
    if count == 0:
        return "lotus needs at least one uncertain input"
    if count > LOTUS_MAX_INPUTS:
        return (
            f"lotus handles at most {LOTUS_MAX_INPUTS} uncertain inputs and {count} are "
            "uncertain: set the other standard uncertainties to 0 or use Monte Carlo"
        )
    return None


def _check_vector(
    name: str, values: tuple[float, ...], count: int, sigma: bool, high: float = math.inf
) -> None:
    if len(values) != count:
        raise FieldError(name, None, f"{{name}} needs {count} values, got {len(values)}")
    for i, v in enumerate(values):
        if not np.isfinite(v):
            raise FieldError(name, i, f"{{name}}: {v} is not a finite number")
        if sigma and v < 0:
            raise FieldError(
                name, i, f"{{name}}: {v:g} is negative; a standard uncertainty must be >= 0"
            )
        if v > high:
            raise FieldError(
                name,
                i,
                f"{{name}}: {v:g} is above {high:g}, beyond a physically meaningful standard "
                f"uncertainty (valid: [0, {high:g}])",
            )


def _check_choices(settings: AnalysisSettings) -> None:
    if settings.robot not in ROBOT_NAMES:
        valid = ", ".join(ROBOT_NAMES)
        raise FieldError("robot", None, f"{{name}} {settings.robot!r} is unknown; valid: {valid}")
    for name in ("joint_dist", "stage_dist"):
        dist = getattr(settings, name)
        if dist not in DIST_CHOICES:
            raise FieldError(
                name, None, f"{{name}} {dist!r} is unknown; valid: {', '.join(DIST_CHOICES)}"
            )
    if settings.method not in METHODS:
        raise FieldError(
            "method",
            None,
            f"{{name}} {settings.method!r} is unknown; valid: {', '.join(METHODS)}",
        )


def _check_method(settings: AnalysisSettings, min_samples: int) -> None:
    if settings.samples < 1:
        raise FieldError(
            "samples", None, f"{{name}} is {settings.samples}; it must be a positive integer"
        )
    if settings.uses_monte_carlo and not settings.adaptive and settings.samples < min_samples:
        raise FieldError(
            "samples",
            None,
            f"{{name}} is {settings.samples}; use at least {min_samples} Monte Carlo trials",
        )
    if settings.method == "lotus":
        reason = lotus_unavailable_reason(settings)
        if reason is not None:
            raise FieldError("method", None, f"{{name}}: {reason}")


def _check_settings(settings: AnalysisSettings, min_samples: int) -> None:
    """Raise ``FieldError`` for the first bad value that does not depend on the robot."""
    _check_vector("joints_deg", settings.joints_deg, N_JOINTS, sigma=False)
    _check_vector("stage_mm", settings.stage_mm, 3, sigma=False)
    _check_vector(
        "joint_sigma_deg", settings.joint_sigma_deg, N_JOINTS, sigma=True, high=MAX_JOINT_SIGMA_DEG
    )
    _check_vector("stage_sigma_um", settings.stage_sigma_um, 3, sigma=True, high=MAX_STAGE_SIGMA_UM)
    _check_choices(settings)
    _check_method(settings, min_samples)
    _check_group_scale(settings)


def _check_group_scale(settings: AnalysisSettings) -> None:
    for group, factor in settings.group_scale:
        if group not in GROUPS:
            raise FieldError(
                "group_scale",
                None,
                f"{{name}}: unknown group {group!r}; valid: {', '.join(GROUPS)}",
            )
        if not np.isfinite(factor) or not 0.0 <= factor <= 10.0:
            raise FieldError(
                "group_scale", None, f"{{name}} {group}={factor:g}: the factor must be in [0, 10]"
            )


def _check_limits(robot: AugmentedRobot, nominal: np.ndarray) -> None:
    """Raise ``FieldError`` for the first input (SI) outside the limits, in user units."""
    limits = robot.limits
    for i, value in enumerate(nominal):
        low, high = limits[i]
        # A relative margin of 1e-12 admits a value typed exactly at the limit (the round
        # trip through deg or mm is not exact in binary).
        tol = 1e-12 * max(1.0, abs(low), abs(high))
        if low - tol <= value <= high + tol:
            continue
        joint = i < N_JOINTS
        scale, unit = (1.0 / DEG_TO_RAD, "deg") if joint else (M_TO_MM, "mm")
        raise FieldError(
            "joints_deg" if joint else "stage_mm",
            i if joint else i - N_JOINTS,
            f"{{name}}: {INPUT_NAMES[i]} = {value * scale:.6g} {unit} is outside its valid "
            f"range [{low * scale:.6g}, {high * scale:.6g}] {unit}",
        )


@dataclass(frozen=True)
class AnalysisRequest:
    """One checked analysis: what was asked, on which model, in SI.

    Build it with ``build_request``; never construct it from unchecked values.

    Attributes:
        settings: The settings as typed (user units; ``seed`` None means "fresh").
        robot: The robot model in use: the nominal one of ``settings.robot`` or one with the
            DH table the UR controller publishes.
        inputs: The SI inputs of ``settings`` (the nine pose inputs in rad and m, inside
            ``robot``'s limits, then any budget inputs).
        seed: The seed the Monte Carlo draws from (drawn once here for a fresh one, so the
            request reproduces); None when the method draws nothing.
        dh_source: ``"nominal"`` or ``"controller"`` (the table read from ``ur_host``).
        ur_host: The controller the DH table was read from, None if not known.
        chain: A kinematic chain of ``robot`` built beforehand, or None (``analyze`` builds
            one); not part of the request's identity.
    """

    settings: AnalysisSettings
    robot: AugmentedRobot
    inputs: InputModel
    seed: int | None
    dh_source: DhSource = "nominal"
    ur_host: str | None = None
    chain: Chain | None = field(default=None, compare=False, repr=False)

    @property
    def joints_rad(self) -> np.ndarray:
        """Return shape (6,), the nominal joint angles in rad."""
        return self.inputs.nominal[:N_JOINTS]

    @property
    def stage_m(self) -> np.ndarray:
        """Return shape (3,), the nominal stage displacements in m."""
        return self.inputs.nominal[N_JOINTS : N_JOINTS + 3]

    def to_command(self) -> str:
        """Return the ``augur analyze`` command line that reproduces this request."""
        return command_line(self.settings, self.seed, self.dh_source, self.ur_host)

    def to_dict(self) -> dict[str, Any]:
        """Return the request in user units as JSON-ready data (a report's ``inputs.json``)."""
        return {
            "settings": dataclasses.asdict(self.settings),
            "units": SETTINGS_UNITS,
            "seed": self.seed,
            "dh_source": self.dh_source,
            "ur_host": self.ur_host,
            "robot_model": self.robot.name,
            "command": self.to_command(),
        }


def build_request(
    settings: AnalysisSettings,
    robot: AugmentedRobot | None = None,
    *,
    dh_source: DhSource = "nominal",
    ur_host: str | None = None,
    chain: Chain | None = None,
    min_samples: int = MIN_SAMPLES,
) -> AnalysisRequest:
    """Check ``settings`` once, convert them to SI once, and return the request.

    Args:
        settings: The settings in user units.
        robot: The model in use; None for the nominal model of ``settings.robot``.
        dh_source: Where ``robot``'s DH table came from.
        ur_host: The controller it was read from, for the reproducing command line.
        chain: ``build_chain(robot)`` if the caller keeps one.
        min_samples: The fewest Monte Carlo trials accepted (the dashboard asks for JCGM
            101's 2000 of a 95 % interval; the command line warns below that instead).

    Raises:
        FieldError: naming the field of the first bad value.
    """
    _check_settings(settings, min_samples)
    robot = robot if robot is not None else make_robot(settings.robot)
    nominal = np.concatenate(
        [
            np.asarray(settings.joints_deg, float) * DEG_TO_RAD,
            np.asarray(settings.stage_mm, float) * MM_TO_M,
        ]
    )
    _check_limits(robot, nominal)
    std = np.concatenate(
        [
            np.asarray(settings.joint_sigma_deg, float) * DEG_TO_RAD,
            np.asarray(settings.stage_sigma_um, float) * UM_TO_M,
        ]
    )
    kinds = (settings.joint_dist,) * N_JOINTS + (settings.stage_dist,) * 3
    inputs = make_inputs(nominal, std, kinds)
    budget = settings.budget
    if budget.entries or budget.correlations:
        inputs = budget.to_inputs(inputs)
        _check_limits(robot, inputs.nominal[: N_JOINTS + 3])  # a budget value may move the pose
    inputs = scale_groups(inputs, dict(settings.group_scale))
    seed = None
    if settings.uses_monte_carlo:
        from kinematics.montecarlo import fresh_seed  # numba: only where Monte Carlo runs

        seed = settings.seed if settings.seed is not None else fresh_seed()
    return AnalysisRequest(
        settings=settings,
        robot=robot,
        inputs=inputs,
        seed=seed,
        dh_source=dh_source,
        ur_host=ur_host,
        chain=chain,
    )


def _budget_flags(settings: AnalysisSettings) -> list[str]:
    """Return the ``--budget``, ``--input``... flags that reproduce the settings' budget."""
    parts = [] if settings.budget_file is None else ["--budget", settings.budget_file]
    parts += flags_of(settings.flag_budget)
    for group, factor in settings.group_scale:
        parts += ["--group-scale", f"{group}={factor:.12g}"]
    return parts


def command_line(
    settings: AnalysisSettings,
    seed: int | None,
    dh_source: DhSource = "nominal",
    ur_host: str | None = None,
) -> str:
    """Return the ``augur analyze`` command line of ``settings`` with ``seed``.

    With the controller's DH table the line reads it again from ``ur_host`` (``H`` where
    the host is not known); the pose is the one analysed, not read from the machine.
    """

    def csv(values: tuple[float, ...]) -> str:
        return ",".join(f"{v:.12g}" for v in values)

    parts = ["augur", "analyze", "--robot", settings.robot]
    for name in ("joints_deg", "stage_mm", "joint_sigma_deg", "stage_sigma_um"):
        parts += [FLAGS[name], csv(getattr(settings, name))]
    for name in ("joint_dist", "stage_dist", "method"):
        parts += [FLAGS[name], getattr(settings, name)]
    if settings.uses_monte_carlo:
        parts += ["--samples", str(settings.samples)]
    if seed is not None:
        parts += ["--seed", str(seed)]
    parts += [
        flag
        for flag, on in (("--adaptive", settings.adaptive), ("--validate", settings.validate))
        if on
    ]
    parts += _budget_flags(settings)
    if dh_source == "controller":
        parts += ["--ur-host", ur_host or "H", "--controller-dh"]
    return shlex.join(parts)


# The paper's worked case (Table 2): all joints at 0, stage at 25 mm on each axis,
# only joint 1 uncertain, Gaussian with sigma = 0.1 deg.
PAPER_TABLE2 = AnalysisSettings(
    stage_mm=(25.0, 25.0, 25.0),
    joint_sigma_deg=(0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
    stage_sigma_um=(0.0, 0.0, 0.0),
)
