"""The step libraries as artifacts of the one pipeline (:mod:`opvc_codegen.artifacts`): the C text and
header of a library, its formulation hash and exports, registration of the committed ones, and
generation on first use of a user robot's into the build cache (:func:`source_dir`)."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import casadi as ca

from ..artifacts import Artifact, fill, sha256_text, template
from ..errors import REGENERATE
from .kernel import build_kernel
from .layouts import EVENT_NAMES, StepLayout, layout
from .methods import (ARTIFACT, BUILTIN_STEP_ROBOTS, LIBRARY_KINDS, ROBUST_M, ROBUST_N, STEP_METHODS,
                      artifact_name, kernel_names, parse_artifact)
from .robots import step_robot, symbolic_dynamics
from .robust import ROBUST_MPAR, ROBUST_PAR

GENERATOR_VERSION = "step_codegen/2"
TEMPLATES = ("step_common.c", "step_wrapper.c", "step_tip.c", "step.h")
ROBUST_TEMPLATES = ("step_common.c", "step_robust.c", "step_wrapper.c", "step.h")


def _header_layout(lay: StepLayout) -> str:
    lines = []
    for title, prefix, lt, total in (("state (in/out)", "STATE", lay.STATE, lay.NSTATE),
                                     ("measurement block", "MEAS", lay.MEAS, lay.NMEAS),
                                     ("run-time parameters", "PAR", lay.PAR, lay.NPAR),
                                     ("output row", "OUT", lay.OUT, lay.NOUT)):
        lines.append(f"/* {title}: double[{total}] */")
        lines.append(f"#define OPVC_STEP_N{prefix} {total}")
        for k, (o, n) in lt.items():
            lines.append(f"#define OPVC_STEP_{prefix}_{k.upper()} {o}" + (f"  /* [{n}] */" if n > 1 else ""))
    for code, nm in EVENT_NAMES.items():
        lines.append(f"#define OPVC_STEP_EVENT_{nm.upper()} {code}")
    return "\n".join(lines)


def _functions(artifact: str = ARTIFACT):
    robot, _ = parse_artifact(artifact)
    return [(kn, build_kernel(meth, law, N, robot=robot), meth, law, N)
            for kn, meth, law, N in kernel_names(artifact)]


def tip_frame(robot: str = "panda") -> str:
    """The nominal model's tip frame whose forward kinematics the robot's libraries export."""
    return step_robot(robot).tip_frame



@lru_cache(maxsize=None)
def _tip_function(robot: str = "panda", name: str = ARTIFACT) -> ca.Function:
    """q -> p: the tip position (forward kinematics, :func:`casadi_dynamics.frame_placement_function`)."""
    d = symbolic_dynamics(robot)
    q = ca.SX.sym("q", d.nv)
    p, _ = d.frame_placement(q, d.model.getFrameId(tip_frame(robot)))
    return ca.Function(f"{name}_tip_kernel", [q], [p], ["q"], ["p"], {"cse": True})


_TIP_PROTO = """/* tip positions (forward kinematics of the nominal model's tip frame {frame}) of n joint
 * configurations: q double[n][NJ] -> p double[n][3]; returns 0 */
int {name}_tip_positions(const double* q, long long n, double* p);
"""


@lru_cache(maxsize=None)
def _generated(artifact: str = ARTIFACT) -> tuple[str, str, str, str]:
    """(C text, header text, formulation hash, README work-size rows) of a step library."""
    robot, kind = parse_artifact(artifact)
    rob = step_robot(robot)
    lay = layout(rob.nj)
    robust = kind == "robust"
    funs = _functions(artifact)
    fp = rob.fingerprint
    templates = ROBUST_TEMPLATES if robust else TEMPLATES
    tipf = _tip_function(robot, artifact)
    parts = [GENERATOR_VERSION, f"nj={rob.nj}", fp, repr(lay.fields), *(f.serialize() for _, f, *_ in funs),
             rob.tip_frame, tipf.serialize()]
    if robust:
        parts += [f"M={ROBUST_M}", repr(ROBUST_PAR), repr(ROBUST_MPAR)]
    parts += [template(t) for t in templates]
    hsh = sha256_text("\n".join(parts))
    cg = ca.CodeGenerator(artifact, {"with_header": False, "casadi_int": "long long int",
                                     "casadi_real": "double"})
    for _, f, *_ in funs:
        cg.add(f)
    cg.add(tipf)
    c_kernels = cg.dump()
    wrappers, protos, table = [], [], []
    for kn, f, meth, law, N in funs:
        wrappers.append(fill("step_wrapper.c", KERNEL=kn, N=N, HORIZON=int(N > 0), LOOKAHEAD=int(robust),
                             M=ROBUST_M, SZ_ARG=f.sz_arg(), SZ_RES=f.sz_res(), SZ_IW=f.sz_iw(), SZ_W=f.sz_w()))
        desc = ROBUST_DESCRIPTION if robust else STEP_METHODS[meth].description
        protos.append(f"/* {desc}, law {law}{f', N = {N}' if N else ''}; "
                      f"work: {f.sz_w()} doubles, {f.sz_iw()} ints, {f.sz_arg()}/{f.sz_res()} pointers "
                      f"on the stack */\n"
                      f"int {kn}(const opvc_step_data* d, double* state, const double* meas, double* out);\n"
                      f"int {kn}_row(const opvc_step_loop* L, long long i);")
        table.append(f"| `{kn}` | {meth} | {law} | {N or '-'} | {f.sz_w()} | {f.sz_iw()} | {f.sz_arg()} | {f.sz_res()} |")
    c_text = (f"/* {artifact}: opvc formulation hash {hsh} (regenerate with `opvc codegen`) */\n"
              + c_kernels.rstrip("\n") + "\n\n"
              + fill("step_common.c", NAME=artifact, HASH=hsh, FINGERPRINT=fp, NJ=rob.nj)
              + (template("step_robust.c") if robust else "")
              + "\n".join(wrappers)
              + fill("step_tip.c", NAME=artifact, TIP_FRAME=rob.tip_frame, SZ_ARG=tipf.sz_arg(),
                     SZ_RES=tipf.sz_res(), SZ_IW=tipf.sz_iw(), SZ_W=tipf.sz_w()))
    h_text = fill("step.h", NAME=artifact, GUARD=f"OPVC_{artifact.upper()}_H", HASH=hsh, MODEL=rob.label,
                  FINGERPRINT=fp, NJ=rob.nj, LAYOUT=_header_layout(lay), NLOCAL=lay.NLOCAL,
                  NP_CELL=lay.NP_CELL, NB_CELL=lay.NB_CELL, NL_CELL=lay.NL_CELL,
                  EXTRA_PROTOS=_TIP_PROTO.format(frame=rob.tip_frame, name=artifact),
                  PROTOS="\n".join(protos),
                  KERNEL_LIST=" \\\n".join(f"  X({kn}, {meth}, {law}, {N})" for kn, _, meth, law, N in funs)
                  + "\n")
    return c_text, h_text, hsh, "\n".join(table)


ROBUST_DESCRIPTION = "robust OPVC (opvc_robust, beyond the paper; M = %d look-ahead)" % ROBUST_M
#: every built-in robot's step libraries
BUILTIN_STEP_ARTIFACTS = tuple(artifact_name(r, k) for r in BUILTIN_STEP_ROBOTS for k in LIBRARY_KINDS)
#: the committed step libraries (generated/): the paper's, the Panda under law (18) (Sec. IV,
#: Table II) and law (37) (Sec. V); the other built-ins are generated on first use into the build
#: cache (:func:`source_dir`; generated/README.md, "What is committed")
STEP_ARTIFACTS = (artifact_name("panda", "ct"), artifact_name("panda", "exp"))


def work_table(artifact: str | None = None) -> str:
    """Markdown rows of the kernels' work sizes (for generated/README.md): one library's, or
    (default) every committed step library's."""
    return "\n".join(_generated(a)[3] for a in ((artifact,) if artifact else STEP_ARTIFACTS))


def work_table_of_headers(folder) -> str:
    """:func:`work_table` read back from the step headers in ``folder`` (their prototypes' work
    comments), without symbolic work: equal to it whenever the headers are current (``opvc
    codegen --check``)."""
    import re

    rows = []
    for art in STEP_ARTIFACTS:
        text = Path(folder, f"{art}.h").read_text()
        for kn, meth, law, N in kernel_names(art):
            m = re.search(r"work: (\d+) doubles, (\d+) ints, (\d+)/(\d+) pointers on the stack \*/\n"
                          rf"int {kn}\(", text)
            if m is None:
                raise ValueError(f"{art}.h has no prototype of {kn}: {REGENERATE_HINT}")
            w, iw, arg, res = m.groups()
            rows.append(f"| `{kn}` | {meth} | {law} | {N or '-'} | {w} | {iw} | {arg} | {res} |")
    return "\n".join(rows)


REGENERATE_HINT = f"regenerate with `{REGENERATE}`"


def step_files(artifact: str = ARTIFACT) -> dict[str, str]:
    c_text, h_text, _, _ = _generated(artifact)
    return {f"{artifact}.c": c_text, f"{artifact}.h": h_text}


def step_hash(artifact: str = ARTIFACT) -> str:
    return _generated(artifact)[2]


def exports(artifact: str = ARTIFACT) -> tuple[str, ...]:
    names = [kn for kn, *_ in kernel_names(artifact)]
    return (f"{artifact}_formulation_hash", f"{artifact}_model_fingerprint", f"{artifact}_layout",
            f"{artifact}_tip_positions", *names, *(kn + "_row" for kn in names))


def _description(artifact: str) -> str:
    robot, kind = parse_artifact(artifact)
    what = {"ct": "PVC, adaptive, OPVC N = 5; law (18)", "exp": "PVC, adaptive, OPVC N = 5; law (37)",
            "ct_n10": "OPVC N = 10; law (18)", "exp_n10": "OPVC N = 10; law (37)",
            "robust": f"opvc_robust, N = {ROBUST_N}, look-ahead M = {ROBUST_M}; laws (18), (37)"}[kind]
    return f"the 1 kHz control step ({what}), nominal {robot} dynamics"


def step_artifact(artifact: str = ARTIFACT) -> Artifact:
    """The :class:`Artifact` of a step library (not registered)."""
    return Artifact(artifact, c_file=f"{artifact}.c", links="libm", exports=exports(artifact),
                    produce=lambda: step_files(artifact), formulation=lambda: step_hash(artifact),
                    description=_description(artifact))


def register() -> None:
    """Register the committed step artifacts in :data:`opvc_codegen.codegen.ARTIFACTS`, the other
    built-ins in :data:`opvc_codegen.codegen.ON_DEMAND` (idempotent)."""
    import functools

    from .. import codegen

    for a in BUILTIN_STEP_ARTIFACTS:
        if a not in STEP_ARTIFACTS:
            codegen.register_on_demand(a, functools.partial(source_dir, a))
        elif a not in codegen.ARTIFACTS:
            codegen.register_artifact(step_artifact(a))


def _source_key(artifact: str) -> str:
    """What a generated-on-first-use library depends on, without symbolic work: the generator (this
    package, the dynamics, the QP, the templates), the casadi version and the model fingerprint."""
    robot, _ = parse_artifact(artifact)
    parts = [GENERATOR_VERSION, artifact, step_robot(robot).fingerprint, step_robot(robot).tip_frame,
             ca.__version__, *(f.read_text() for f in _generator_files()),
             *(template(t) for t in sorted(set(TEMPLATES + ROBUST_TEMPLATES)))]
    return sha256_text("\n".join(parts))[:16]


def _generator_files() -> list[Path]:
    """The Python sources the step kernels are generated from: this package, the symbolic dynamics
    and the QP with its explicit solver (a module or a package)."""
    from .. import casadi_dynamics, qp, qp_explicit

    files = sorted(Path(__file__).resolve().parent.glob("*.py"))
    for mod in (casadi_dynamics, qp, qp_explicit):
        f = Path(mod.__file__).resolve()
        files += sorted(f.parent.glob("*.py")) if f.name == "__init__.py" else [f]
    return files


def source_dir(artifact: str):
    """Where the step library ``artifact`` is: ``None`` (the committed ``generated/``) for one of
    :data:`STEP_ARTIFACTS`, else (another built-in, a user robot's) a folder of the build cache
    with its generated sources and manifest, written on first use (a progress line on stderr;
    code generation takes a few seconds, the compile that follows 10-30 s) and keyed by
    :func:`_source_key`."""
    robot, _ = parse_artifact(artifact)
    if artifact in STEP_ARTIFACTS:
        return None
    from ..artifacts import MANIFEST, cache_root
    from ..codegen import generate_on_first_use

    out = Path(cache_root()) / "generated" / f"{artifact}-{_source_key(artifact)}"
    if (out / MANIFEST).is_file():
        return out
    return generate_on_first_use(step_artifact(artifact), out,
                                 f"the compiled step {artifact} ({step_robot(robot).label})")
