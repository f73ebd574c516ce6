import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

# small dense problems: one BLAS thread (two competing threads are many times slower on this size)
threadpool_limits(1)

REPO = Path(__file__).resolve().parents[1]

# property-based tests: a fixed, fast, derandomised profile (the same examples on every run and machine, no
# example database); HYPOTHESIS_PROFILE=thorough explores more
try:
    from hypothesis import HealthCheck, settings
except ImportError:  # hypothesis comes with the test extra; without it only test_properties.py cannot run
    pass
else:
    settings.register_profile("ci", max_examples=30, deadline=None, derandomize=True, database=None,
                              print_blob=True, suppress_health_check=[HealthCheck.too_slow,
                                                                      HealthCheck.filter_too_much])
    settings.register_profile("thorough", max_examples=500, deadline=None, database=None, print_blob=True)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def letter_b_path() -> Path | None:
    """The paper's handwritten B (shared test data beside the repository), if present."""
    env = os.environ.get("GMRGP_LETTER_B")
    candidates = [Path(env)] if env else []
    candidates.append(REPO.parent / "shared" / "data" / "2Dletters" / "B.mat")
    return next((p for p in candidates if p.is_file()), None)


@pytest.fixture(scope="session")
def real_b_demos():
    path = letter_b_path()
    if path is None:
        pytest.skip("the shared letter-B data is not available")
    from scipy.io import loadmat

    demos = loadmat(path)["demos"][0]
    return [demos[i]["pos"][0][0].T for i in range(5)]


@pytest.fixture(scope="session")
def b_model():
    """A GMM (C = 6) and GMR on synthetic B demonstrations."""
    import gmrgp

    demos = gmrgp.make_letter_b(5, 200, random_state=1)
    x, y = gmrgp.stack_demos(demos)
    gmm = gmrgp.GaussianMixture(6).fit(np.hstack([x, y]), n_demos=5)
    return x, y, gmm, gmrgp.GMR(gmm, 1)


def _chromium() -> str | None:
    for name in (os.environ.get("CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture
def screenshot():
    """``screenshot(html_path, png_path, profile) -> RGB array``: a page rendered by headless Chromium (file://, no
    server); the test is skipped where no Chromium is installed (Debian package chromium)."""
    browser = _chromium()
    if browser is None:
        pytest.skip("headless Chromium not installed (Debian package chromium)")
    mpimg = pytest.importorskip("matplotlib.image")

    def take(html_path, png_path, profile):
        cmd = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
               "--disable-sync", "--no-first-run", "--hide-scrollbars", f"--user-data-dir={profile}",
               f"--screenshot={png_path}", "--window-size=800,600", "--virtual-time-budget=15000",
               f"file://{os.path.abspath(html_path)}"]
        subprocess.run(cmd, check=True, timeout=180, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        return mpimg.imread(png_path)[..., :3]

    return take


def set_object_paths(html: str) -> set[str]:
    """The scene-tree paths a static meshcat page draws (its base64 msgpack commands, decoded)."""
    import base64

    import umsgpack

    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)
    commands = [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]
    return {c.get("path", "") for c in commands if c["type"] == "set_object"}


def kuka_like(path, n_demos=15, random_state=0):
    """Reaching motions recorded on another robot, in metres and seconds, each at its own speed: an (N, 1) cell
    'data' of 6 x T arrays [position; velocity] and the sample time 'dt', as a KUKA LWR recording is saved. The
    generator is docs/recordings.md's first block (one definition: the page's), run here."""
    text = (REPO / "docs" / "recordings.md").read_text(encoding="utf-8")
    ns = {}
    exec(text.split("```python\n")[1].split("\n```")[0].replace('record_kuka_like("kuka_demos.mat")', ""), ns)
    return ns["record_kuka_like"](path, n_demos=n_demos, random_state=random_state)



def pose_plan():
    """A 6-D plan: positions along x, the tool turning about y, coupled 6 x 6 gains."""
    import pinocchio as pin

    import robots

    n = 20
    t = 0.01 * np.arange(n + 1)
    rot = np.array([pin.exp3(np.array([0.0, 0.3 * s, 0.1])) for s in np.linspace(0, 1, n + 1)])
    K = np.diag([400.0, 500.0, 600.0, 20.0, 30.0, 40.0]) + 5.0 * (np.eye(6, k=1) + np.eye(6, k=-1))
    return robots.CartesianPlan(t, np.column_stack([0.4 + t, 0 * t, 0.3 + 0 * t]), np.tile([1.0, 0, 0], (n + 1, 1)),
                                np.zeros((n, 3)), K, 2 * np.sqrt(np.diag(np.diag(K))), rotation=rot,
                                angular_velocity=np.tile([0.0, 0.3, 0.0], (n + 1, 1)))
