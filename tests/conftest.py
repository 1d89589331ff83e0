import os
from pathlib import Path

import numpy as np
import pytest
import torch

# the reference fixtures (RVO2's ORCA outputs, the original GST's weights and outputs) live in
# the repository, so a clean clone runs every equivalence test; CROWDRL_FIXTURES points elsewhere
FIXTURES = Path(os.environ.get("CROWDRL_FIXTURES", Path(__file__).resolve().parent / "data"))


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run slow tests")


# `pytest -m quick`: the modules that train nothing (simulator, rewards, metrics, statistics,
# config, report); a few minutes instead of the suite's ~15
QUICK_MODULES = {"test_artefacts.py", "test_claims.py", "test_config.py", "test_convergence.py",
                 "test_imports.py", "test_metrics.py", "test_neutral_report.py",
                 "test_report.py", "test_restarts.py", "test_rewards.py",
                 "test_shared_machine.py", "test_sim.py", "test_stats.py"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in QUICK_MODULES:
            item.add_marker(pytest.mark.quick)
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: pass --runslow to run")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    if not FIXTURES.exists():
        pytest.fail(f"reference fixtures not found at {FIXTURES}")
    return FIXTURES


@pytest.fixture(scope="module")
def paper_names():
    """The paper's method names (`crowdrl.experiment.report.paper_naming`) for a module's report
    calls: `crowdrl.report` alone keys and labels a method by its plain name."""
    from crowdrl.experiment.report import paper_naming
    from crowdrl.report.naming import using_naming

    with using_naming(paper_naming()):
        yield


@pytest.fixture(scope="module")
def one_thread():
    """Run a module single-threaded (many small ops; 2 threads only add sync overhead)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def rvo2(fixtures_dir) -> dict[str, np.ndarray]:
    """RVO2's own ORCA outputs (``orca_rvo2_cases.npz``, format in the fixtures' README)."""
    path = fixtures_dir / "orca_rvo2_cases.npz"
    if not path.exists():
        pytest.fail(f"missing fixture {path}")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
