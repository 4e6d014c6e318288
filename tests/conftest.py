import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# ../shared/data beside the checkout (or /work/shared/data, for a worktree elsewhere on the
# developers' machine); $CALHARP_SHARED alone when set (a missing folder then skips those tests)
_CANDIDATES = ([Path(os.environ["CALHARP_SHARED"]) / "data"] if "CALHARP_SHARED" in os.environ
               else [ROOT.parent / "shared" / "data", Path("/work/shared/data")])
SHARED_DATA = next((p for p in _CANDIDATES if p.exists()), _CANDIDATES[0])
BUNDLED = ROOT / "src" / "calharp" / "data"


def shared(rel: str) -> Path:
    """A photo of ../shared/data, or skip the test when it is absent (fresh clones elsewhere)."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"{p} not available")
    return p


@pytest.fixture(scope="session")
def harp_photo() -> Path:
    return BUNDLED / "harp_test.png"


@pytest.fixture(scope="session")
def shared_photo():
    """``shared_photo("discorpy/x.jpg")``: a path in ../shared/data, or skip if it is absent."""
    return shared
