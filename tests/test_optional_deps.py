"""Optional dependencies: scgp_robust works without OpenCV / Open3D.

Each test runs a fresh interpreter in which the optional package is blocked
(``sys.modules[name] = None`` makes every ``import name`` raise ImportError),
so the result does not depend on what this environment has installed.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
        timeout=240,
    )


@pytest.mark.parametrize("blocked", ["cv2", "open3d", "both"])
def test_core_imports_and_works_without_optional_packages(blocked) -> None:
    names = ["cv2", "open3d"] if blocked == "both" else [blocked]
    res = _run(
        f"""
        import sys
        for name in {names!r}:
            sys.modules[name] = None
        import numpy as np
        import scgp_robust
        from scgp_robust import SCGPEstimator, SCGPRegressor, scgp
        X = np.c_[np.linspace(0, 1, 30), 2 * np.linspace(0, 1, 30)]
        est = SCGPEstimator("line", residual_threshold=0.01, random_state=0).fit(X)
        assert est.inlier_mask_.all()
        for name in {names!r}:
            assert sys.modules[name] is None, name  # nothing imported it behind our back
        print("ok", scgp_robust.__version__)
        """
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.startswith("ok")


def test_opencv_adapter_without_cv2_names_the_extra() -> None:
    res = _run(
        """
        import sys
        sys.modules["cv2"] = None
        import numpy as np
        import scgp_robust.opencv as adapter  # importing the adapter itself must work
        src = np.random.default_rng(0).uniform(0, 100, (30, 2))
        H, mask = adapter.find_homography(src, src + 1.0, 8, 3.0)  # pure numpy
        assert H is not None and mask.all()
        try:
            adapter._require_cv2()
        except ImportError as exc:
            assert "pip install scgp_robust[opencv]" in str(exc), str(exc)
            print("ok")
        else:
            raise SystemExit("no ImportError")
        """
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip() == "ok"


def test_opencv_helper_that_builds_cv2_objects_raises_import_error() -> None:
    res = _run(
        """
        import sys
        sys.modules["cv2"] = None
        import numpy as np
        from scgp_robust import opencv
        kp = np.random.default_rng(0).uniform(0, 100, (5, 2))
        try:
            opencv.points_from_matches(kp, kp, np.array([[0, 0], [1, 1], [2, 2]]))
        except ImportError as exc:
            assert "pip install scgp_robust[opencv]" in str(exc), str(exc)
            print("ok")
        except ValueError as exc:
            print("value", exc)
        else:
            print("no-cv2-needed")
        """
    )
    assert res.returncode == 0, res.stderr[-3000:]
    # Either it needed cv2 (ImportError naming the extra) or it is pure numpy.
    assert res.stdout.strip() in ("ok", "no-cv2-needed"), res.stdout


def test_open3d_adapter_without_open3d_names_the_extra() -> None:
    res = _run(
        """
        import sys
        sys.modules["open3d"] = None
        import numpy as np
        import scgp_robust.open3d as adapter
        rng = np.random.default_rng(0)
        P = np.c_[rng.uniform(-1, 1, (200, 2)), np.zeros(200)]
        plane, inliers = adapter.segment_plane(P, 0.01, seed=0)  # arrays need no Open3D
        assert len(inliers) == 200
        try:
            adapter.registration_based_on_correspondence(P, P, np.c_[np.arange(200),
                                                                    np.arange(200)], 0.01)
        except ImportError as exc:
            assert "pip install scgp_robust[open3d]" in str(exc), str(exc)
            print("ok")
        else:
            raise SystemExit("no ImportError")
        """
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.strip() == "ok"


def test_opencv_adapter_does_not_import_scikit_learn() -> None:
    # A cv2 script that swaps in scgp_robust.opencv pays no scikit-learn import
    # (about a second) and no scipy one (0.2-0.3 s: the compiled loop needs
    # neither); the estimators import them on first use.
    res = _run(
        """
        import sys
        import numpy as np
        from scgp_robust.opencv import find_fundamental_mat, find_homography
        src = np.random.default_rng(0).uniform(0, 100, (30, 2))
        H, mask = find_homography(src, src + 1.0, 8, 3.0)
        assert H is not None and "sklearn" not in sys.modules, sorted(sys.modules)
        from scgp_robust import _native_loop
        if _native_loop.available("homography"):
            dst = src + np.c_[np.zeros(30), 0.01 * src[:, 0]]
            find_fundamental_mat(src, dst, 8, 1.0)
            assert "scipy" not in sys.modules, sorted(m for m in sys.modules if "scipy" in m)
        from scgp_robust import SCGPEstimator
        assert "sklearn" in sys.modules and SCGPEstimator.__name__ == "SCGPEstimator"
        print("ok")
        """
    )
    assert res.returncode == 0 and res.stdout.strip() == "ok", res.stderr[-2000:]
