"""The vehicle and its actuators as an FMI 2.0 model-exchange FMU, from the same trace.

:func:`build_vehicle_fmu` writes ``NAME.fmu`` for the vehicle of a closed loop (the
actuator blocks and the flexible HFV joined by name, :func:`hfvctl.export.sil.plant_system`):
CasADi's C of the checked trace ``(t, x, u, p) -> (dx, y)`` that software in the loop
flies, wrapped in the FMI 2.0 model-exchange functions (``fmu.c``), compiled with
:data:`hfvctl.export.ccode.CFLAGS` against the FMI headers FMPy ships. The importer's
integrator advances it (FMPy's CVode, a Modelica tool's, …).

Variables, value references in this order: the continuous states (``causality="local"``,
``initial="exact"``, start = the loop's initial state, named as python-control names
them, e.g. ``hfv_V``), their derivatives (``der(hfv_V)``), the inputs (``Phi_cmd``,
``delta_e_cmd``, ``d_V``, ``d_gamma``, ``d_Q``; start = the trim commands and no
disturbance), the outputs (the vehicle's: ``V``, ``h``, ``alpha``, ``qbar``, …), and the
parameters (``causality="parameter"``, ``variability="fixed"``, named by their origin
in the blocks, e.g. ``hfv.m``).

No event indicators: the dead-zone and the Bouc–Wen hysteresis are continuous
right-hand sides with kinks, which a variable-step integrator passes by shortening its
step, as hfvctl's own CVODES runs do (``numberOfEventIndicators="0"``). The instance
is allocated through the environment's ``allocateMemory``; FMU state get/set and
directional derivatives are not provided (declared so in the model description).
"""

from __future__ import annotations

import os
import tempfile
import uuid
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

__all__ = ["build_vehicle_fmu", "vehicle_trace"]


def vehicle_trace(spec):
    """``(vehicle, traced, x0, p, parameter names)`` of ``spec``'s vehicle: the system
    :func:`hfvctl.export.sil.plant_system`, its checked trace, its initial state, the
    parameter vector and the parameters' names."""
    from hfvctl.export.discrete import _parameter_names, checked_trace
    from hfvctl.export.sil import plant_system

    vehicle = plant_system(spec)
    own = spec.block_initial_states()
    x0 = np.concatenate([own[b.name] for b in vehicle.syslist])
    traced = checked_trace(vehicle, x0, "the FMU would be another vehicle")
    return (vehicle, traced, x0, traced.parameter_values(vehicle),
            _parameter_names(traced, vehicle))


def _variable(name, ref, attrs, real, description="") -> str:
    desc = f' description="{escape(description)}"' if description else ""
    return (f'    <ScalarVariable name="{escape(name)}" valueReference="{ref}" {attrs}{desc}>'
            f"<Real {real}/></ScalarVariable>")


def _model_description(name, guid, traced, x0, u0, p, pnames) -> str:
    from hfvctl import __version__
    from hfvctl.export.ccode import UNITS

    nx = traced.nstates
    rows = []
    for i, s in enumerate(traced.state_labels):
        rows.append(_variable(s, i, 'causality="local" variability="continuous" '
                              'initial="exact"', f'start="{float(x0[i])!r}"'))
    for i, s in enumerate(traced.state_labels):   # index is 1-based in ModelVariables
        rows.append(_variable(f"der({s})", nx + i, 'causality="local" '
                              'variability="continuous" initial="calculated"',
                              f'derivative="{i + 1}"'))
    ref = 2 * nx
    for s, v in zip(traced.input_labels, u0):
        rows.append(_variable(s, ref, 'causality="input" variability="continuous"',
                              f'start="{float(v)!r}"', f"[{UNITS.get(s, '-')}]"))
        ref += 1
    first_output = len(rows)
    for s in traced.output_labels:
        rows.append(_variable(s, ref, 'causality="output" variability="continuous" '
                              'initial="calculated"', "", f"[{UNITS.get(s, '-')}]"))
        ref += 1
    for s, v in zip(pnames, p):
        rows.append(_variable(s, ref, 'causality="parameter" variability="fixed" '
                              'initial="exact"', f'start="{float(v)!r}"'))
        ref += 1
    outputs = [first_output + 1 + i for i in range(len(traced.output_labels))]
    derivatives = [nx + 1 + i for i in range(nx)]
    unknown = "\n".join
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{{guid}}}"
  description="the vehicle and actuators of an hfvctl closed loop (its trace)"
  generationTool="hfvctl {__version__}" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="{name}" canGetAndSetFMUstate="false"
    canSerializeFMUstate="false" providesDirectionalDerivative="false"
    canNotUseMemoryManagementFunctions="false" completedIntegratorStepNotNeeded="true">
    <SourceFiles>
      <File name="fmu.c"/>
    </SourceFiles>
  </ModelExchange>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{unknown(f'      <Unknown index="{i}"/>' for i in outputs)}
    </Outputs>
    <Derivatives>
{unknown(f'      <Unknown index="{i}"/>' for i in derivatives)}
    </Derivatives>
    <InitialUnknowns>
{unknown(f'      <Unknown index="{i}"/>' for i in sorted(outputs + derivatives))}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def _fmu_c(name, guid, fn, nx, nu, ny, x0, u0, p) -> str:
    from hfvctl.export.fmu import COMMON_C, instantiate_c

    instantiate = instantiate_c("fmi2ModelExchange", "    start(s);")

    def array(v):
        return ", ".join(repr(float(a)) for a in v) or "0.0"

    sizes = {k: max(int(getattr(fn, f"sz_{k}")()), 1) for k in ("arg", "res", "iw", "w")}
    return f"""/* fmu.c: FMI 2.0 model exchange around {name}_casadi.c, by hfvctl. */
#include <math.h>
#include <string.h>

#include "fmi2Functions.h"

#if defined(__GNUC__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wunused-parameter"
#endif
#include "{name}_casadi.c"
#if defined(__GNUC__)
#pragma GCC diagnostic pop
#endif

#define NX {nx}
#define NU {nu}
#define NY {ny}
#define NP {len(p)}
#define GUID "{{{guid}}}"

static const double X0[NX] = {{{array(x0)}}};
static const double U0[NU] = {{{array(u0)}}};
static const double P0[NP > 0 ? NP : 1] = {{{array(p)}}};

typedef struct {{
    fmi2CallbackFunctions cb;
    double t, x[NX], u[NU], p[NP > 0 ? NP : 1], dx[NX], y[NY];
    int initialised;
}} Instance;

#define UNUSED(x) (void) (x)

/* dx and y at (t, x, u, p): CasADi's function, work arrays on the stack */
static int evaluate(Instance *s)
{{
    const casadi_real *arg[{sizes['arg']}];
    casadi_real *res[{sizes['res']}];
    casadi_int iw[{sizes['iw']}];
    casadi_real w[{sizes['w']}];
    arg[0] = &s->t;
    arg[1] = s->x;
    arg[2] = s->u;
    arg[3] = s->p;
    res[0] = s->dx;
    res[1] = s->y;
    return {name}_casadi_ode(arg, res, iw, w, 0);
}}

static void start(Instance *s)
{{
    s->t = 0.0;
    memcpy(s->x, X0, sizeof s->x);
    memcpy(s->u, U0, sizeof s->u);
    memcpy(s->p, P0, sizeof s->p);
    s->initialised = 0;
}}

{COMMON_C}
{instantiate}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real t0, fmi2Boolean stopDefined, fmi2Real stop)
{{
    UNUSED(tolDefined); UNUSED(tol); UNUSED(stopDefined); UNUSED(stop);
    ((Instance *) c)->t = t0;
    return fmi2OK;
}}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {{ UNUSED(c); return fmi2OK; }}
fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{{ ((Instance *) c)->initialised = 1; return fmi2OK; }}
fmi2Status fmi2Terminate(fmi2Component c) {{ UNUSED(c); return fmi2OK; }}
fmi2Status fmi2Reset(fmi2Component c) {{ start((Instance *) c); return fmi2OK; }}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{{
    Instance *s = (Instance *) c;
    size_t i;
    if (evaluate(s)) return fmi2Error;
    for (i = 0; i < n; i++) {{
        fmi2ValueReference r = vr[i];
        if (r < NX) v[i] = s->x[r];
        else if (r < 2 * NX) v[i] = s->dx[r - NX];
        else if (r < 2 * NX + NU) v[i] = s->u[r - 2 * NX];
        else if (r < 2 * NX + NU + NY) v[i] = s->y[r - 2 * NX - NU];
        else if (r < 2 * NX + NU + NY + NP) v[i] = s->p[r - 2 * NX - NU - NY];
        else return fmi2Error;
    }}
    return fmi2OK;
}}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[])
{{
    Instance *s = (Instance *) c;
    size_t i;
    for (i = 0; i < n; i++) {{
        fmi2ValueReference r = vr[i];
        if (r < NX && !s->initialised) s->x[r] = v[i];
        else if (r >= 2 * NX && r < 2 * NX + NU) s->u[r - 2 * NX] = v[i];
        else if (r >= 2 * NX + NU + NY && r < 2 * NX + NU + NY + NP && !s->initialised)
            s->p[r - 2 * NX - NU - NY] = v[i];
        else return fmi2Error;   /* derivatives, outputs; start values after initialisation */
    }}
    return fmi2OK;
}}

fmi2Status fmi2EnterEventMode(fmi2Component c) {{ UNUSED(c); return fmi2OK; }}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *info)
{{
    UNUSED(c);
    info->newDiscreteStatesNeeded = fmi2False;
    info->terminateSimulation = fmi2False;
    info->nominalsOfContinuousStatesChanged = fmi2False;
    info->valuesOfContinuousStatesChanged = fmi2False;
    info->nextEventTimeDefined = fmi2False;
    info->nextEventTime = 0.0;
    return fmi2OK;
}}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {{ UNUSED(c); return fmi2OK; }}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noPriorState,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation)
{{
    UNUSED(c); UNUSED(noPriorState);
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real t) {{ ((Instance *) c)->t = t; return fmi2OK; }}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{{
    Instance *s = (Instance *) c;
    if (nx != NX) return fmi2Error;
    memcpy(s->x, x, sizeof s->x);
    return fmi2OK;
}}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{{
    Instance *s = (Instance *) c;
    if (nx != NX) return fmi2Error;
    memcpy(x, s->x, sizeof s->x);
    return fmi2OK;
}}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real dx[], size_t nx)
{{
    Instance *s = (Instance *) c;
    if (nx != NX || evaluate(s)) return fmi2Error;
    memcpy(dx, s->dx, sizeof s->dx);
    return fmi2OK;
}}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real z[], size_t nz)
{{ UNUSED(c); UNUSED(z); return nz ? fmi2Error : fmi2OK; }}

/* the scale of each state: its start value's magnitude (altitude ~ 1e5 ft, angles ~ 1) */
fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{{
    size_t i;
    UNUSED(c);
    if (nx != NX) return fmi2Error;
    for (i = 0; i < NX; i++) x[i] = fabs(X0[i]) > 1.0 ? fabs(X0[i]) : 1.0;
    return fmi2OK;
}}
"""


def build_vehicle_fmu(spec, out: str | os.PathLike[str], name: str = "hfv_vehicle") -> Path:
    """Write ``out`` (a ``.fmu`` path): ``spec``'s vehicle and actuators as an FMI 2.0
    model-exchange FMU (module docstring), sources and Linux 64-bit binary. Written
    whole (temporary file, then rename).

    Raises ``ValueError`` for a name that is not a C identifier, without FMPy (the FMI
    headers) or a C compiler, and :class:`hfvctl.sim.tracing.UntraceableSystem` for a
    vehicle whose blocks do not trace.
    """
    import re

    import casadi as ca

    from hfvctl.export.ccode import c_compiler, casadi_sources
    from hfvctl.export.fmu import fmi_headers, package_fmu

    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(f"name must be a C identifier, got {name!r}")
    fmi_headers()
    c_compiler()  # both refused before the trace
    _, traced, x0, p, pnames = vehicle_trace(spec)
    u0 = np.zeros(len(traced.input_labels))
    u0[:2] = spec.initial_commands()
    f = traced.function
    fn = ca.Function(f"{name}_casadi_ode", f.sx_in(), f.call(f.sx_in()),
                     ["t", "x", "u", "p"], ["dx", "y"])
    guid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"hfvctl-vehicle:{name}:{traced.key}:"
                          f"{np.asarray(p).tobytes().hex()}:{x0.tobytes().hex()}"))
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for fname, text in casadi_sources(fn, f"{name}_casadi").items():
            (src / fname).write_text(text)
        (src / "fmu.c").write_text(_fmu_c(name, guid, fn, traced.nstates, len(u0),
                                          len(traced.output_labels), x0, u0, p))
        return package_fmu(Path(tmp), name,
                           _model_description(name, guid, traced, x0, u0, p, pnames), out)
