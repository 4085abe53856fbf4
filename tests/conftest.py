from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_CT = REPO.parent / "shared" / "real_ct" / "vhp_male_ct_neck"


def workbench_cli(*args):
    """Run ``python -m workbench.cli ARGS`` (paths and numbers as text), output decoded as UTF-8."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True, encoding="utf-8")


def elbow_template_and_motion(folder: Path, start_deg: float, end_deg: float, rate_hz: float) -> tuple[Path, Path]:
    """The upper-limb template written to ``folder/arm`` (1100 kg/m^3) and a minimum-jerk
    MOTION.csv of UH.theta_u from ``start_deg`` to ``end_deg`` in 1 s: ``(model.json, motion)``."""
    from workbench_dynamics.motion import minimum_jerk

    assert workbench_cli("model", "template", "upper-limb", "--out", folder / "arm", "--density", 1100).returncode == 0
    motion = folder / "m.csv"
    time, values = minimum_jerk([start_deg], [end_deg], 1.0, rate_hz=rate_hz)
    motion.write_text("time,UH.theta_u\n" + "".join(f"{t},{v}\n" for t, v in zip(time, values[:, 0])))
    return folder / "arm" / "model.json", motion


def run_files(folder: Path) -> dict[str, str]:
    """Relative path -> SHA-256 of every file of a run folder but its ``provenance.json``
    (timings, versions): what two runs of one recipe must have the same."""
    from workbench.pipeline.run import content_hash

    return {p.relative_to(folder).as_posix(): content_hash(p) for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "provenance.json"}


@pytest.fixture(scope="session")
def phantom():
    from workbench.synthetic.phantom import make_phantom

    return make_phantom(0)


@pytest.fixture(scope="session")
def real_ct_dir():
    if not REAL_CT.is_dir():
        pytest.skip(f"real CT slices not found at {REAL_CT} (they live in ../shared/real_ct, never in the repo)")
    return REAL_CT


def disk_image(shape=(160, 160), centre=(80.3, 77.6), radius=35.2, inside=100.0, outside=0.0, blur=1.0, noise=2.0, seed=0):
    """Partial-volume disk (8x8 supersampled), blurred and noisy: an analytic boundary."""
    from scipy.ndimage import gaussian_filter

    s = 8
    rows = (np.arange(shape[0] * s) + 0.5) / s - 0.5
    cols = (np.arange(shape[1] * s) + 0.5) / s - 0.5
    r, c = np.meshgrid(rows, cols, indexing="ij")
    cover = ((r - centre[0]) ** 2 + (c - centre[1]) ** 2 < radius**2).reshape(shape[0], s, shape[1], s).mean((1, 3))
    image = outside + (inside - outside) * cover
    image = gaussian_filter(image, blur) + np.random.default_rng(seed).normal(0, noise, shape)
    return image.astype(np.float32)


def circle(centre, radius, n=2000):
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([centre[0] + radius * np.sin(t), centre[1] + radius * np.cos(t)])


@pytest.fixture(scope="session")
def variant_phantom():
    """The phantom of another make (workbench.synthetic.phantom: other grey levels and colours, a
    2-5 px cortex, rotated anatomy, loosely drawn polygons)."""
    from workbench.synthetic.phantom import make_phantom

    return make_phantom(0, make="variant")


def pytest_sessionfinish(session, exitstatus):
    session.config.workbench_exit_status = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    """End a test run that loaded MeshLab without its native teardown, which frees memory twice
    at exit and turned a run of passing tests into exit 134 (see ``workbench.cli.main.end_process``)."""
    status = getattr(config, "workbench_exit_status", None)
    if status is None or hasattr(config, "workerinput"):  # an xdist worker ends as xdist says
        return
    from workbench.cli.main import end_process

    end_process(status)
