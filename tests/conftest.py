import os
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# The property tests draw the same examples on every run and machine (a failure is reproducible,
# and CI cannot pass or fail by luck); SPINFIT_HYPOTHESIS=explore draws new ones each run.
settings.register_profile("fixed", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("SPINFIT_HYPOTHESIS", "fixed"))

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).parent))

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "recordings"


@pytest.fixture(scope="session")
def recordings_dir():
    return RECORDINGS
