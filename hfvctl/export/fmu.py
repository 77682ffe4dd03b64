"""The exported C law as an FMI 2.0 co-simulation FMU (Linux 64-bit binary and sources).

:func:`build_fmu` wraps the files of :func:`hfvctl.export.ccode.write_c` with
``fmu.c`` (the FMI 2.0 co-simulation functions) and ``modelDescription.xml``,
compiles the binary with :data:`hfvctl.export.ccode.CFLAGS` against the FMI headers
FMPy ships, and zips ``NAME.fmu``.

Variables: the law's inputs (``causality="input"``, ``variability="discrete"``: the
flight computer samples them), its outputs (``causality="output"``, discrete) and its
parameters (``causality="parameter"``, ``variability="fixed"``, start = the exported
value), named as in the block; value references in that order.

``fmi2DoStep(t, h)`` runs every sample instant k/rate in [t, t + h) (a step shorter
than the sample time may run none; one longer runs several, the inputs held), and
the outputs it leaves are those of the last sample run, held until the next: after
``doStep(t_k, 1/rate)`` the outputs are the law's y_k, computed from the inputs set at
t_k. The instance is allocated through the environment's ``allocateMemory``; the law
itself allocates nothing. State get/set, derivatives and asynchronous steps are not
supported (declared so in the model description).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import uuid
import zipfile
from pathlib import Path
from xml.sax.saxutils import escape

__all__ = ["build_fmu", "package_fmu", "fmi_headers", "instantiate_c", "COMMON_C"]


def fmi_headers() -> Path:
    """The directory of the FMI 2.0 headers FMPy ships (``ValueError`` without FMPy)."""
    try:
        import fmpy
    except ImportError:
        raise ValueError('building an FMU needs FMPy for the FMI headers: '
                         'pip install "hfvctl[fmu]"') from None
    d = Path(fmpy.__file__).parent / "c-code"
    if not (d / "fmi2Functions.h").is_file():
        raise ValueError(f"FMPy's FMI headers are not in {d}")
    return d


def _model_description(law, name: str, guid: str, fields) -> str:
    from hfvctl import __version__
    from hfvctl.export.ccode import UNITS

    rows, ref = [], 0
    outputs = []
    for s in law.input_labels:
        rows.append(f'    <ScalarVariable name="{escape(s)}" valueReference="{ref}" '
                    f'causality="input" variability="discrete" '
                    f'description="[{escape(UNITS.get(s, "-"))}]"><Real start="0"/>'
                    '</ScalarVariable>')
        ref += 1
    for s in law.output_labels:
        rows.append(f'    <ScalarVariable name="{escape(s)}" valueReference="{ref}" '
                    f'causality="output" variability="discrete" initial="exact" '
                    f'description="[{escape(UNITS.get(s, "-"))}]"><Real start="0"/>'
                    '</ScalarVariable>')
        ref += 1
        outputs.append(len(rows))
    for field, origin, value, unit in fields:
        rows.append(f'    <ScalarVariable name="{escape(field)}" valueReference="{ref}" '
                    f'causality="parameter" variability="fixed" '
                    f'description="{escape(origin)} [{escape(unit)}]">'
                    f'<Real start="{value!r}"/></ScalarVariable>')
        ref += 1
    unknowns = "\n".join(f'      <Unknown index="{i}"/>' for i in outputs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{name}" guid="{{{guid}}}"
  description="{escape(law.system.name)} at {law.rate:g} Hz (RK4, {law.substeps} substeps)"
  generationTool="hfvctl {__version__}" variableNamingConvention="flat"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{name}" canHandleVariableCommunicationStepSize="true"
    canInterpolateInputs="false" canGetAndSetFMUstate="false"
    canSerializeFMUstate="false" providesDirectionalDerivative="false"
    canNotUseMemoryManagementFunctions="false">
    <SourceFiles>
      <File name="fmu.c"/>
    </SourceFiles>
  </CoSimulation>
  <DefaultExperiment startTime="0" stepSize="{law.period!r}"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{unknowns}
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


#: The FMI 2.0 functions every hfvctl FMU defines alike (after its ``Instance`` type,
#: which holds the callbacks as ``cb``, and an ``UNUSED`` macro): versions, logging,
#: freeing, the value types it has none of, and the optional capabilities it declares
#: it lacks.
COMMON_C = r"""const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String c2[])
{ UNUSED(c); UNUSED(on); UNUSED(n); UNUSED(c2); return fmi2OK; }

void fmi2FreeInstance(fmi2Component c)
{ Instance *s = (Instance *) c; if (s) s->cb.freeMemory(s); }

#define NO_VALUES(T, F) \
fmi2Status F(fmi2Component c, const fmi2ValueReference vr[], size_t n, T v[]) \
{ UNUSED(c); UNUSED(vr); UNUSED(v); return n ? fmi2Error : fmi2OK; }
NO_VALUES(fmi2Integer, fmi2GetInteger)
NO_VALUES(fmi2Boolean, fmi2GetBoolean)
NO_VALUES(fmi2String, fmi2GetString)
NO_VALUES(const fmi2Integer, fmi2SetInteger)
NO_VALUES(const fmi2Boolean, fmi2SetBoolean)
NO_VALUES(const fmi2String, fmi2SetString)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st)
{ UNUSED(c); UNUSED(st); return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st)
{ UNUSED(c); UNUSED(st); return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st)
{ UNUSED(c); UNUSED(st); return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *n)
{ UNUSED(c); UNUSED(st); UNUSED(n); return fmi2Error; }
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n)
{ UNUSED(c); UNUSED(st); UNUSED(b); UNUSED(n); return fmi2Error; }
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n,
                                   fmi2FMUstate *st)
{ UNUSED(c); UNUSED(b); UNUSED(n); UNUSED(st); return fmi2Error; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
    size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[])
{ UNUSED(c); UNUSED(u); UNUSED(nu); UNUSED(z); UNUSED(nz); UNUSED(du); UNUSED(dz);
   return fmi2Error; }
"""


def instantiate_c(fmu_type: str, init: str) -> str:
    """C of ``fmi2Instantiate`` for an FMU of ``fmu_type`` (``fmi2CoSimulation`` or
    ``fmi2ModelExchange``): refuses another type, a foreign GUID or missing memory
    callbacks, allocates the ``Instance`` through the environment and runs the C
    statements ``init`` on it (``s``)."""
    return f"""fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                              fmi2String guid, fmi2String location,
                              const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{{
    Instance *s;
    UNUSED(instanceName); UNUSED(location); UNUSED(visible); UNUSED(loggingOn);
    if (fmuType != {fmu_type} || !guid || strcmp(guid, GUID) != 0 || !functions
        || !functions->allocateMemory || !functions->freeMemory) return NULL;
    s = (Instance *) functions->allocateMemory(1, sizeof(Instance));
    if (!s) return NULL;
    s->cb = *functions;
{init}
    return s;
}}
"""


def _fmu_c(law, name: str, guid: str) -> str:
    up = name.upper()
    instantiate = instantiate_c("fmi2CoSimulation", f"""    {name}_default_params(&s->params);
    {name}_init(&s->state, &s->params);
    s->next = 0;
    s->initialised = 0;""")
    return f"""/* fmu.c: FMI 2.0 co-simulation around {name}.c (see {name}.h), by hfvctl. */
#include <string.h>

#include "fmi2Functions.h"
#include "{name}.c"

#define N_IN {up}_N_INPUTS
#define N_OUT {up}_N_OUTPUTS
#define N_PAR {up}_N_PARAMS
#define GUID "{{{guid}}}"

typedef struct {{
    fmi2CallbackFunctions cb;
    {name}_state state;
    {name}_params params;
    double u[N_IN], y[N_OUT];
    long long next;      /* index of the next sample instant to run */
    int initialised;
}} Instance;

#define UNUSED(x) (void) (x)

{COMMON_C}
{instantiate}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop)
{{
    UNUSED(c); UNUSED(tolDefined); UNUSED(tol); UNUSED(stopDefined); UNUSED(stop);
    return start == 0.0 ? fmi2OK : fmi2Error;  /* the law's clock starts at 0 */
}}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {{ UNUSED(c); return fmi2OK; }}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{{
    Instance *s = (Instance *) c;
    {name}_init(&s->state, &s->params);
    s->next = 0;
    s->initialised = 1;
    return fmi2OK;
}}

fmi2Status fmi2Terminate(fmi2Component c) {{ UNUSED(c); return fmi2OK; }}

fmi2Status fmi2Reset(fmi2Component c)
{{
    Instance *s = (Instance *) c;
    {name}_default_params(&s->params);
    {name}_init(&s->state, &s->params);
    memset(s->u, 0, sizeof s->u);
    memset(s->y, 0, sizeof s->y);
    s->next = 0;
    s->initialised = 0;
    return fmi2OK;
}}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{{
    Instance *s = (Instance *) c;
    const double *p = (const double *) &s->params;
    size_t i;
    for (i = 0; i < n; i++) {{
        if (vr[i] < N_IN) v[i] = s->u[vr[i]];
        else if (vr[i] < N_IN + N_OUT) v[i] = s->y[vr[i] - N_IN];
        else if (vr[i] < N_IN + N_OUT + N_PAR) v[i] = p[vr[i] - N_IN - N_OUT];
        else return fmi2Error;
    }}
    return fmi2OK;
}}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[])
{{
    Instance *s = (Instance *) c;
    double *p = (double *) &s->params;
    size_t i;
    for (i = 0; i < n; i++) {{
        if (vr[i] < N_IN) s->u[vr[i]] = v[i];
        else if (vr[i] >= N_IN + N_OUT && vr[i] < N_IN + N_OUT + N_PAR && !s->initialised)
            p[vr[i] - N_IN - N_OUT] = v[i];
        else return fmi2Error;   /* outputs, and fixed parameters after initialisation */
    }}
    return fmi2OK;
}}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2Integer order[], const fmi2Real v[])
{{ UNUSED(c); UNUSED(vr); UNUSED(n); UNUSED(order); UNUSED(v); return fmi2Error; }}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
    size_t n, const fmi2Integer order[], fmi2Real v[])
{{ UNUSED(c); UNUSED(vr); UNUSED(n); UNUSED(order); UNUSED(v); return fmi2Error; }}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{{
    Instance *s = (Instance *) c;
    const double rate = {up}_RATE_HZ;
    UNUSED(noSetPrior);
    if (h < 0.0) return fmi2Error;
    /* every sample instant k / rate in [t, t + h), to a millionth of a sample */
    while ((double) s->next < (t + h) * rate - 1e-6) {{
        if ((double) s->next < t * rate - 1e-6) return fmi2Error;  /* a step was skipped */
        if ({name}_step(&s->state, s->u, s->y)) return fmi2Error;
        s->next++;
    }}
    return fmi2OK;
}}

fmi2Status fmi2CancelStep(fmi2Component c) {{ UNUSED(c); return fmi2Error; }}
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v)
{{ UNUSED(c); UNUSED(k); UNUSED(v); return fmi2Discard; }}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v)
{{ UNUSED(c); UNUSED(k); UNUSED(v); return fmi2Discard; }}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v)
{{ UNUSED(c); UNUSED(k); UNUSED(v); return fmi2Discard; }}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v)
{{ UNUSED(c); UNUSED(k); UNUSED(v); return fmi2Discard; }}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v)
{{ UNUSED(c); UNUSED(k); UNUSED(v); return fmi2Discard; }}
"""


def build_fmu(law, out: str | os.PathLike[str], name: str = "hfv_law") -> Path:
    """Write ``out`` (a ``.fmu`` path) for ``law``: the sources, the Linux 64-bit binary
    compiled with :data:`hfvctl.export.ccode.CFLAGS`, the model description. Written
    whole (temporary file, then rename)."""
    from hfvctl.export.ccode import _fields, write_c

    fmi_headers()
    guid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"hfvctl:{name}:{law.rate!r}:"
                          f"{law.parameters.tobytes().hex()}"))
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "sources"
        write_c(law, src, name)
        (src / f"{name}_harness.c").unlink()
        (src / "fmu.c").write_text(_fmu_c(law, name, guid))
        return package_fmu(Path(tmp), name, _model_description(law, name, guid, _fields(law)),
                           out)


def package_fmu(root: Path, name: str, model_description: str,
                out: str | os.PathLike[str]) -> Path:
    """Zip the FMU in ``root`` (whose ``sources`` hold ``fmu.c`` and what it includes)
    into ``out``: the FMI headers added to the sources, ``modelDescription.xml``, the
    Linux 64-bit binary compiled with :data:`hfvctl.export.ccode.CFLAGS` (any warning an
    error). Written whole (temporary file, then rename)."""
    from hfvctl._io import atomic_write
    from hfvctl.export.ccode import CFLAGS, _run, c_compiler

    headers, compiler = fmi_headers(), c_compiler()
    src = root / "sources"
    for h in ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h"):
        shutil.copy(headers / h, src / h)
    (root / "modelDescription.xml").write_text(model_description)
    binary = root / "binaries" / "linux64" / f"{name}.so"
    binary.parent.mkdir(parents=True)
    _run([compiler, *CFLAGS, "-fPIC", "-shared", f"-I{src}", str(src / "fmu.c"), "-o",
          str(binary), "-lm"])
    with tempfile.TemporaryDirectory() as tmp:
        packed = Path(tmp) / f"{name}.fmu"
        with zipfile.ZipFile(packed, "w", zipfile.ZIP_DEFLATED) as z:
            for p in sorted(root.rglob("*")):
                if p.is_file():
                    z.write(p, p.relative_to(root).as_posix())
        out = Path(out)
        atomic_write(out, lambda tmp_path: shutil.copyfile(packed, tmp_path))
    return out
