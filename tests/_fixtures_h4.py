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
