from __future__ import annotations

import pytest

from service.robots import get_robot


@pytest.fixture(scope="module")
def iiwa7():
    return get_robot("iiwa7")
