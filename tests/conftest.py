import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# The photos by others: $CALHARP_SHARED/data when that is set, else ../shared/data beside the
# checkout; the tests that need them skip when the folder is absent (a fresh clone elsewhere)
SHARED_DATA = (Path(os.environ["CALHARP_SHARED"]) / "data" if os.environ.get("CALHARP_SHARED")
               else ROOT.parent / "shared" / "data")
BUNDLED = ROOT / "src" / "calharp" / "data"


def shared(rel: str) -> Path:
    """A photo of the shared data (``SHARED_DATA``), or skip the test when it is absent."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"{p} not available")
    return p


@pytest.fixture(scope="session")
def harp_photo() -> Path:
    return BUNDLED / "harp_test.png"


@pytest.fixture(scope="session")
def shared_photo():
    """``shared_photo("discorpy/x.jpg")``: a path in the shared data, or skip if it is absent."""
    return shared
