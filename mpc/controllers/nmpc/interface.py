"""The C step's interface, defined once: its statuses, command sources and input and output records.

The C declarations (``enum speedmpc_status``, ``enum speedmpc_source``, ``speedmpc_input``,
``speedmpc_output``) are emitted from these tables into the generated ``speedmpc_problem.h``
(:func:`c_declarations`), and the ctypes structures of the Python binding are built from the same
tables (:func:`ctypes_structure`), so that no field, code or name is written twice.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass


@dataclass(frozen=True)
class Code:
    """One value of a C enumeration: its name and what it means."""

    name: str
    doc: str


STATUSES = (
    Code("Solve_Succeeded", "converged: the step's infinity norm below the tolerance"),
    Code("Iteration_Done", "rti: the real-time iteration's command (prepared plan plus feedback)"),
    Code("Maximum_Iterations_Exceeded", "sqp: iteration cap reached; the last iterate is applied, flagged"),
    Code("Deadline_Reached", "the time budget ran out; the last accepted iterate is applied if there is one"),
    Code("invalid_input", "a non-finite or out-of-range input; nothing was solved"),
    Code("Non_Finite_Iterate", "the rollout or the QP became NaN or infinite"),
    Code("QP_Failed", "the QP solver stopped at its iteration cap (or stalled) with no acceptable iterate"),
    Code("not_initialised", "speedmpc_init (or speedmpc_prepare before speedmpc_feedback) was not called"),
)
"""The C step's statuses, in the order of their codes."""
STATUS_NAMES = tuple(s.name for s in STATUSES)
APPLIED_STATUSES = ("Solve_Succeeded", "Iteration_Done")
"""Statuses of a step whose plan is the primary law's command; a plan applied with another status
(the capped or late iterate) keeps that status, so that the caller counts it."""

SOURCES = (
    Code("plan", "this step's plan"),
    Code("shifted_plan", "the step failed: the previous plan, shifted by the samples since"),
    Code("none", "no plan left: throttle and brake are 0, apply your own fallback"),
)
"""Where a returned command comes from (``speedmpc_output.source``), in the order of their codes."""
SOURCE_NAMES = tuple(s.name for s in SOURCES)
_SOURCE_C_NAMES = ("SPEEDMPC_FROM_PLAN", "SPEEDMPC_FROM_SHIFTED_PLAN", "SPEEDMPC_NO_COMMAND")


@dataclass(frozen=True)
class Field:
    """One member of a C record: name, C type (``double``, ``int`` or ``const double *``), meaning."""

    name: str
    kind: str
    doc: str


INPUT_FIELDS = (
    Field("speed", "double", "measured speed [m/s], >= 0"),
    Field("load", "double", "engine load state [-], in [0, 1]"),
    Field("previous_throttle", "double", "command applied over the last sample, in [0, 1]"),
    Field("previous_brake", "double", "in [0, 1]"),
    Field("payload", "double", "extra mass [kg], >= 0"),
    Field("gear", "int", "engaged gear, 1 .. SPEEDMPC_N_GEARS"),
    Field("speed_ref", "const double *", "reference speed at t + k Ts, k = 0..N: SPEEDMPC_HORIZON + 1 values [m/s]"),
    Field("grade", "const double *", "grade angle over the horizon, k = 0..N-1: SPEEDMPC_HORIZON values [rad]"),
    Field("headwind", "const double *", "headwind over the horizon, k = 0..N-1: SPEEDMPC_HORIZON values [m/s]"),
    Field("speed_limit", "const double *",
          "speed limit, k = 0..N, or NULL for none [m/s] (used if SPEEDMPC_SPEED_LIMIT)"),
    Field("lead_gap", "double", "radar: gap to the lead vehicle [m], INFINITY for none (used if SPEEDMPC_FOLLOW_LEAD)"),
    Field("lead_speed", "double", "radar: the lead's speed [m/s], >= 0"),
    Field("lead_accel", "double", "radar: the lead's acceleration [m/s^2]"),
)
"""``speedmpc_input``: what the controller sees at a sample."""

OUTPUT_FIELDS = (
    Field("throttle", "double", "command to apply until the next sample, in [0, 1]"),
    Field("brake", "double", "in [0, 1]; throttle and brake are never both positive"),
    Field("status", "int", "enum speedmpc_status"),
    Field("source", "int", "enum speedmpc_source"),
    Field("iterations", "int", "SQP iterations (linearisations) taken"),
    Field("qp_iterations", "int", "interior-point iterations, all QPs of the step"),
    Field("deadline_missed", "int", "1 if SPEEDMPC_DEADLINE ran out during the step"),
    Field("line_search_failures", "int", "iterations whose line search ended without sufficient decrease"),
    Field("step_norm", "double", "infinity norm of the last step of the efforts"),
    Field("merit", "double", "merit function of the returned plan"),
    Field("prepare_time", "double", "[s] speedmpc_prepare (RTI), or 0"),
    Field("feedback_time", "double", "[s] speedmpc_feedback (RTI), or the whole SQP solve"),
)
"""``speedmpc_output``: what one step returns."""

_CTYPES = {"double": ctypes.c_double, "int": ctypes.c_int, "const double *": ctypes.POINTER(ctypes.c_double)}


def _enum(name: str, codes: tuple[Code, ...], c_names: tuple[str, ...]) -> list[str]:
    lines = [f"enum {name} {{"]
    lines += [f"    {c_name} = {code},  /* {value.doc} */" for code, (value, c_name) in enumerate(zip(codes, c_names))]
    return [*lines, "};"]


def _record(name: str, doc: str, fields: tuple[Field, ...]) -> list[str]:
    lines = [f"/* {doc} */", "typedef struct {"]
    for field in fields:
        declaration = f"{field.kind}{'' if field.kind.endswith('*') else ' '}{field.name};"
        lines.append(f"    {declaration:<32} /* {field.doc} */")
    return [*lines, f"}} {name};"]


def c_declarations() -> str:
    """The C enumerations of the statuses and sources, the status-name table and the two records."""
    status_names = ", ".join(f'"{s.name}"' for s in STATUSES)
    lines = [
        *_enum("speedmpc_status", STATUSES, tuple(f"SPEEDMPC_{s.name.upper()}" for s in STATUSES)),
        f"#define SPEEDMPC_STATUS_NAMES {{{status_names}}}",
        f"#define SPEEDMPC_N_STATUSES {len(STATUSES)}",
        "",
        "/* Where the returned command comes from (speedmpc_output.source). */",
        *_enum("speedmpc_source", SOURCES, _SOURCE_C_NAMES),
        "",
        *_record("speedmpc_input", "What the controller sees at a sample.", INPUT_FIELDS),
        "",
        *_record("speedmpc_output", "What one step returns.", OUTPUT_FIELDS),
    ]
    return "\n".join(lines)


def ctypes_structure(name: str, fields: tuple[Field, ...]) -> type[ctypes.Structure]:
    """A ctypes structure laid out as the C record of ``fields``."""
    return type(name, (ctypes.Structure,), {"_fields_": [(f.name, _CTYPES[f.kind]) for f in fields]})
