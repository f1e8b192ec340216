"""Session-wide test configuration: how the parallel workers (pytest-xdist) share the work.

The cells of a notebook run in order in one kernel, so each notebook is one group
(``--dist loadgroup``): all its cells go to the same worker. Everything else is spread freely.
"""

import pytest


def pytest_collection_modifyitems(config, items):
    for item in items:
        path = getattr(item, "path", None)
        if path is not None and path.suffix == ".ipynb":
            item.add_marker(pytest.mark.xdist_group(path.stem))
