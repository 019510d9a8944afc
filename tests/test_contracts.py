"""The declared value sets of the data contracts are enforced where the records are made."""

from __future__ import annotations

import numpy as np
import pytest

from stages.common.scene import BOX_ROLES, Box
from stages.plan.model import FAILURE_KINDS, INSTANCE_STATUSES, Failure, InstancePlan


def test_box_roles_are_enforced() -> None:
    for role in BOX_ROLES:
        assert Box("b", np.eye(4), (0.1, 0.1, 0.1), role).role == role
    with pytest.raises(ValueError, match="role 'shelf' is not one of"):
        Box("b", np.eye(4), (0.1, 0.1, 0.1), "shelf")


def test_failure_kinds_and_instance_statuses_are_enforced() -> None:
    def fail(kind: str) -> Failure:
        return Failure(0, "carry", kind, (), np.zeros(7), np.eye(4), "why")

    assert [fail(k).kind for k in FAILURE_KINDS] == list(FAILURE_KINDS)
    with pytest.raises(ValueError, match="failure kind 'oops'"):
        fail("oops")
    for status in INSTANCE_STATUSES:
        assert InstancePlan(3, status, [], None).status == status
    with pytest.raises(ValueError, match="instance 3: status 'done'"):
        InstancePlan(3, "done", [], None)
