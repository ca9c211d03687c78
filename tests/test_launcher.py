"""The population launcher keeps Hydra's launcher contract: Hydra's own launcher test suites, run on it."""

import pytest
from hydra.test_utils.launcher_common_tests import IntegrationTestSuite, LauncherTestSuite
from hydra.version import VersionBase, setbase


@pytest.fixture(autouse=True)
def compat_version_base():
    """Hydra's suites expect its compatibility defaults (no version_base: 1.1); other tests here set 1.3."""
    previous = VersionBase.instance().getbase()
    setbase("1.1")
    yield
    VersionBase.instance().version_base = previous


@pytest.mark.parametrize("launcher_name, overrides", [("population", [])])
class TestPopulationLauncher(LauncherTestSuite):
    pass


@pytest.mark.slow
@pytest.mark.parametrize(
    "task_launcher_cfg, extra_flags",
    [({}, ["-m", "hydra/job_logging=hydra_debug", "hydra/job_logging=disabled", "hydra/launcher=population"])],
)
class TestPopulationLauncherIntegration(IntegrationTestSuite):
    pass
