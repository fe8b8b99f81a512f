"""The fault catalogue's real-time cases (a sim-plant process, the wall clock) are marked
`realtime` like every other real-time test, so `-m "not realtime"` leaves them out."""
import pytest


def pytest_collection_modifyitems(items):
    for item in items:
        case = getattr(item, "callspec", None) and item.callspec.params.get("case")
        if getattr(case, "mode", None) == "realtime":
            item.add_marker(pytest.mark.realtime)
