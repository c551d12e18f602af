"""Code generation of the convex TOPP solver (23)-(27): the NLP of :mod:`opvc_codegen.topp_nlp`
(stage-wise, fatrop) as C, registered as an artifact of :mod:`opvc_codegen.codegen`.

Generated files: ``opvc_topp_K<K>.c`` (CasADi's code for the fatrop ``nlpsol`` plus the wrapper
of ``templates/topp_wrapper.c``: ``opvc_topp_K<K>_solve``, ``_sizes``, ``_formulation_hash``) and
``opvc_topp_K<K>.h`` (``templates/topp.h``: sizes, layouts, the wrapper's prototypes). The C
includes casadi's fatrop headers and links the casadi wheel's ``libfatrop``/``libblasfeo``: it
needs exactly the casadi version it was generated with (recorded in the manifest; pyproject.toml
pins it). Like every generated ipopt/fatrop solver it returns 0 even when the problem is
infeasible: :class:`opvc_codegen.topp_solvers.ToppSolver` checks the residual and names the worst
constraint.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca

from .artifacts import Artifact, fill, sha256_text, template
from .topp_grid import DEFAULT_K, N_JOINTS, check_K
from .topp_nlp import artifact_name, topp_layout, topp_nlp
from .topp_solvers import make_nlpsol, solver_options

GENERATOR_VERSION = "topp_codegen/3"
TEMPLATES = ("topp_wrapper.c", "topp.h")
#: grid sizes for which the TOPP solver is generated (K = 1000 is the scenarios' default)
TOPP_GRID_SIZES = (DEFAULT_K,)


@lru_cache(maxsize=8)
def topp_formulation_hash(K: int = DEFAULT_K, n: int = N_JOINTS, plugin: str = "fatrop") -> str:
    """sha256 of the symbolic formulation (expression graph, bounds, options, templates); not of
    the casadi version (the manifest records that)."""
    K = check_K(K)
    nlp, lay = topp_nlp(K, n), topp_layout(K, n)
    fun = ca.Function("nlp", [nlp.z, nlp.p], [nlp.f, nlp.g], ["z", "p"], ["f", "g"])
    parts = [GENERATOR_VERSION, f"K={K};n={n};plugin={plugin}",
             repr(sorted(solver_options(K, plugin, n).items())), fun.serialize(),
             lay.lbg.tobytes().hex(), lay.ubg.tobytes().hex(), *(template(t) for t in TEMPLATES)]
    return sha256_text("\n".join(parts))


def generate_topp_artifact(K: int = DEFAULT_K, n: int = N_JOINTS, plugin: str = "fatrop") -> dict[str, str]:
    """filename → text of the generated TOPP solver (byte-identical on regeneration)."""
    K = check_K(K)
    name = artifact_name(K)
    lay = topp_layout(K, n)
    solver = make_nlpsol(K, plugin, n)
    hsh = topp_formulation_hash(K, n, plugin)
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    cg.add(solver)
    kw = dict(NAME=name, UNAME=name.upper(), GUARD=f"{name.upper()}_H", K=K, N=n, NZ=lay.nz,
              NP=lay.n_p, NG=lay.ng, HASH=hsh, FUN=solver.name(), CASADI=ca.__version__)
    banner = f"/* {name}: opvc formulation hash {hsh} (regenerate with `opvc codegen`) */\n"
    return {f"{name}.c": banner + cg.dump() + fill("topp_wrapper.c", **kw),
            f"{name}.h": fill("topp.h", **kw)}


def register() -> None:
    """Register the TOPP artifact(s) in :data:`opvc_codegen.codegen.ARTIFACTS` (idempotent)."""
    from . import codegen

    for K in TOPP_GRID_SIZES:
        name = artifact_name(K)
        if name not in codegen.ARTIFACTS:
            codegen.register_artifact(Artifact(
                name, c_file=f"{name}.c", links="casadi-fatrop",
                exports=(f"{name}_solve", f"{name}_sizes", f"{name}_formulation_hash"),
                produce=(lambda K=K: generate_topp_artifact(K)),
                formulation=(lambda K=K: topp_formulation_hash(K)),
                description=f"convex TOPP (23)-(27) solver (fatrop), K = {K}"))
