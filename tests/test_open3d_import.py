"""sbgrasp imports Open3D without its Plotly viewer (Plotly and Dash), and the viewer still works."""

from __future__ import annotations

import subprocess
import sys
import textwrap


def test_open3d_is_loaded_without_dash_and_its_plotly_viewer_loads_on_first_use():
    code = textwrap.dedent("""
        import sys
        from sbgrasp.detectors.antipodal import estimate_normals
        import numpy as np
        pts = np.random.default_rng(0).random((200, 3))
        n = estimate_normals(pts, np.array([0.0, 0.0, 2.0]))
        assert n.shape == (200, 3) and np.allclose(np.linalg.norm(n, axis=1), 1.0)
        assert "open3d" in sys.modules
        assert "dash" not in sys.modules and "plotly" not in sys.modules, "the viewer was imported"
        import open3d as o3d
        from sbgrasp.core.open3d_import import load_open3d
        assert load_open3d() is o3d
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        fig = o3d.visualization.get_plotly_fig([pc])
        assert type(fig).__name__ == "Figure" and "dash" in sys.modules
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("ok")
