"""Session fixtures shared by the offline-side test modules (test_cli_topp, test_topp)."""

import pytest


@pytest.fixture(scope="session")
def cylinder_toppra_fine(shared, cylinder_offline):
    """{"nominal": T, "true": T}: toppra (collocation) on the built-in cylinder's joint path and the
    nominal / true model's limits, refined to K = 4000 (:func:`opvc_codegen.toppra_ref.toppra_T`),
    once per session across xdist workers (``shared``; a float round-trips JSON exactly)."""
    from opvc_codegen.toppra_ref import toppra_T

    def make():
        off = cylinder_offline
        return {"nominal": toppra_T(off.robot, off.joint_path, 4000)[0],
                "true": toppra_T(off.robot_true, off.joint_path, 4000)[0]}

    return shared("cylinder_toppra_4000", make)


@pytest.fixture(scope="session")
def cylinder_toppra_1000(shared, cylinder_offline):
    """{"nominal": (T, wall s), "true": (T, wall s)}: toppra (collocation) on the built-in
    cylinder's joint path at K = 1000 (:func:`opvc_codegen.toppra_ref.toppra_T`, the call
    ``topp_solver.toppra_solve`` makes), one model per first use, once per session across xdist
    workers (``shared``); test_topp's and test_topp_codegen's checks read the same solve."""
    from opvc_codegen.toppra_ref import toppra_T

    def get(which):
        robot = {"nominal": cylinder_offline.robot, "true": cylinder_offline.robot_true}[which]
        return tuple(shared(f"cylinder_toppra_1000_{which}",
                            lambda: list(toppra_T(robot, cylinder_offline.joint_path, 1000))))

    return get
