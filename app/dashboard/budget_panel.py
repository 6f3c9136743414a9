"""The sigma tab's budget part: a folder per group, its scale slider, and "load budget file".

The pose inputs (q1..q6, sx sy sz) keep their boxes above; every further input of
``kinematics.parameters`` gets a number box in its group's folder (collapsed by default),
in the unit a budget shows it in (um, urad, ppm, counts, K), and each group a slider that
multiplies all its standard uncertainties, the pose inputs' included (0 to 10x). A
"correlations" folder holds the correlation coefficients as text, ``theta2,theta3=0.4;
a2,a3=-0.2`` (what ``--correlate`` takes, one pair after another), applied by its button:
the browser sends the box at each keystroke, and a half-typed pair is no request. A
loaded file fills the boxes and the correlations; its nominal deviations, distributions
and expansion coefficient stay with it (the boxes carry standard uncertainties only).
``read`` turns the handles into the request's ``flag_budget`` and ``group_scale``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import viser

from app.dashboard.handles import set_value
from app.formats.budget import (
    BudgetEntry,
    UncertaintyBudget,
    budget_from_text,
    display_unit,
    from_si,
    pairs_from_text,
    pairs_to_text,
    to_si,
)
from kinematics.model import INPUT_NAMES
from kinematics.parameters import DEFAULT_CTE_PER_K, GROUP_OF, GROUPS, PARAMETER_NAMES

SCALE_RANGE = (0.0, 10.0)
UPLOAD_LIMIT_BYTES = 1_000_000
"""A budget file is a few kB; anything far larger is not one (and is not parsed)."""

_UNIT_LABEL = {"um": "µm", "urad": "µrad", "deg": "°", "ppm": "ppm", "counts": "counts", "K": "K"}


def extra_names(group: str) -> tuple[str, ...]:
    """Return the inputs of ``group`` beyond the nine pose inputs."""
    return tuple(n for n in PARAMETER_NAMES if GROUP_OF[n] == group and n not in INPUT_NAMES)


@dataclass
class BudgetPanel:
    """The handles of the budget part of the sigma tab.

    Attributes:
        sigma: Input name -> its number box (display unit).
        scale: Group -> its scale slider.
        cte: The expansion-coefficient box (1e-6 / K).
        pairs: The correlations box (``NAME1,NAME2=R; ...``), a draft until applied.
        apply: The "apply correlations" button.
        upload: The "load budget file" button.
        status: What is loaded, or why a file was refused.
        loaded: The last budget file accepted, None before any.
        applied: The correlations analysed from now on (the box's, once applied).
    """

    sigma: dict[str, viser.GuiNumberHandle[float]]
    scale: dict[str, viser.GuiSliderHandle[float]]
    cte: viser.GuiNumberHandle[float]
    pairs: viser.GuiTextHandle
    apply: viser.GuiButtonHandle
    upload: viser.GuiUploadButtonHandle
    status: viser.GuiMarkdownHandle
    loaded: UncertaintyBudget | None = field(default=None)
    applied: tuple[tuple[str, str, float], ...] = ()

    @property
    def handles(self) -> list[viser.GuiInputHandle[Any]]:
        """Return every handle whose change asks for a new analysis."""
        return [*self.sigma.values(), *self.scale.values(), self.cte]

    def read(self, strict: bool = False) -> tuple[UncertaintyBudget, tuple[tuple[str, float], ...]]:
        """Return (the budget of the boxes, the group scales) as the request holds them.

        Args:
            strict: Raise ValueError naming the first box that is not a finite number
                >= 0; otherwise such a box counts as empty (for reads that only need the
                pose, while the message of the strict read is on screen).
        """
        loaded = self.loaded
        entries = []
        for name, handle in self.sigma.items():
            unit = display_unit(name)
            typed = float(handle.value)
            before = loaded.entry(name) if loaded is not None else None
            if not math.isfinite(typed) or typed < 0.0:
                if strict:
                    raise ValueError(
                        f"σ {name} ({_UNIT_LABEL[unit]}) is {typed:g}; "
                        "a standard uncertainty must be a finite number >= 0"
                    )
                typed = 0.0
            if typed == 0.0 and before is None:
                continue
            entries.append(_entry(name, to_si(name, typed, unit), unit, before))
        correlations = self.applied
        cte = float(self.cte.value) * 1e-6
        try:
            budget = UncertaintyBudget(tuple(entries), correlations, cte)
        except ValueError as exc:
            if strict:
                raise ValueError(f"CTE (1e-6 / K): {exc}") from None
            budget = UncertaintyBudget(tuple(entries), correlations)
        scales = tuple((g, float(h.value)) for g, h in self.scale.items() if float(h.value) != 1.0)
        return budget, scales

    def show(self, budget: UncertaintyBudget, scales: tuple[tuple[str, float], ...]) -> None:
        """Put ``budget`` and the group scales into the boxes (callbacks suppressed)."""
        for name, handle in self.sigma.items():
            entry = budget.entry(name)
            set_value(
                handle,
                0.0 if entry is None else round(from_si(entry.sigma, display_unit(name)), 9),
            )
        factors = dict(scales)
        for group, slider in self.scale.items():
            set_value(slider, factors.get(group, 1.0))
        set_value(self.cte, round(budget.cte_per_k * 1e6, 9))
        self.applied = budget.correlations
        set_value(self.pairs, pairs_to_text(budget.correlations))

    def apply_pairs(self) -> None:
        """Take the correlations box as the correlations to analyse.

        Raises:
            ValueError: one line quoting the first bad pair (also shown in the panel); the
                box keeps what was typed, for mending, and nothing changes.
        """
        try:
            self.applied = pairs_from_text(str(self.pairs.value))
        except ValueError as exc:
            self.status.content = f"**⚠ correlations not applied:** {exc}"
            raise
        self.status.content = f"Correlations applied: {len(self.applied)} pair(s)."

    def load(self, content: bytes, name: str) -> UncertaintyBudget:
        """Parse an uploaded budget file and keep it; the status shows what was loaded.

        Raises:
            ValueError: one line naming the file and what is wrong (also shown in the panel).
        """
        try:
            if len(content) > UPLOAD_LIMIT_BYTES:
                raise ValueError(f"{name} is {len(content)} bytes; a budget file is a few kB")
            try:
                text = content.decode("utf-8")
            except UnicodeDecodeError:
                raise ValueError(f"{name} is not UTF-8 text") from None
            budget = budget_from_text(text, name)
        except ValueError as exc:
            self.status.content = f"**⚠ not loaded:** {exc}"
            raise
        self.accept(budget, name)
        return budget

    def accept(self, budget: UncertaintyBudget, name: str) -> None:
        """Keep ``budget`` (read from ``name``) as the loaded one and say so in the panel."""
        self.loaded = budget
        pairs = len(budget.correlations)
        self.status.content = (
            f"Loaded **{name}**: {len(budget.entries)} inputs"
            + (f", {pairs} correlation(s)" if pairs else "")
            + ". Values and distributions come from the file; the boxes set the "
            "standard uncertainties and the correlations."
        )


def _entry(name: str, sigma: float, unit: str, before: BudgetEntry | None) -> BudgetEntry:
    """Return the entry of a box: the file's value and distribution, the box's sigma."""
    if before is None:
        dist = "uniform" if name.startswith("quant") else "normal"
        return BudgetEntry(name=name, sigma=sigma, distribution=dist, unit=unit, source="dashboard")
    return BudgetEntry(
        name=name,
        sigma=sigma,
        value=before.value,
        distribution=before.distribution,
        unit=unit,
        source=before.source,
    )


def build_budget_panel(gui: viser.GuiApi, initial: UncertaintyBudget) -> BudgetPanel:
    """Create the group folders (collapsed), their sliders and boxes, and the upload button."""
    upload = gui.add_upload_button(
        "load budget file",
        icon=viser.Icon.UPLOAD,
        mime_type=".toml,text/plain,application/toml",
        hint="a TOML budget (augur analyze --budget format, e.g. assets/budget.example.toml)",
    )
    status = gui.add_markdown("No budget file loaded: the groups below start at 0.")
    sigma: dict[str, viser.GuiNumberHandle[float]] = {}
    scale: dict[str, viser.GuiSliderHandle[float]] = {}
    cte: viser.GuiNumberHandle[float] | None = None
    for group in GROUPS:
        with gui.add_folder(f"{group}", expand_by_default=False):
            scale[group] = gui.add_slider(
                f"{group} σ ×",
                min=SCALE_RANGE[0],
                max=SCALE_RANGE[1],
                step=0.1,
                initial_value=1.0,
                hint=f"multiply every standard uncertainty of the {group} group",
            )
            for name in extra_names(group):
                unit = display_unit(name)
                entry = initial.entry(name)
                value = 0.0 if entry is None else from_si(entry.sigma, unit)
                sigma[name] = gui.add_number(
                    f"σ {name} ({_UNIT_LABEL[unit]})", value, min=0.0, step=0.001
                )
            if group == "thermal":
                cte = gui.add_number(
                    "CTE (1e-6 / K)",
                    initial.cte_per_k * 1e6 if initial.entries else DEFAULT_CTE_PER_K * 1e6,
                    min=0.0,
                    step=0.1,
                    hint="linear expansion of the links; dT acts on every a and d through it",
                )
    assert cte is not None
    with gui.add_folder("correlations", expand_by_default=False):
        pairs = gui.add_text(
            "pairs (r)",
            pairs_to_text(initial.correlations),
            hint="correlation coefficients of inputs that have a σ, -1 to 1, as NAME1,NAME2=R "
            "separated by ';' (e.g. theta2,theta3=0.4; a2,a3=-0.2); correlated inputs "
            "must be normal. Analysed once applied.",
        )
        apply = gui.add_button("apply correlations", hint="analyse with the pairs above")
    return BudgetPanel(
        sigma=sigma,
        scale=scale,
        cte=cte,
        pairs=pairs,
        apply=apply,
        upload=upload,
        status=status,
        applied=initial.correlations,
    )
