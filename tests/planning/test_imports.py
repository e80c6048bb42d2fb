import subprocess
import sys


def test_planning_never_imports_open3d_rerun_click_or_torch():
    code = (
        "import sys, planning.planner, planning.validation, tests.planning.lattice_scenes, planning.models.rocksample, planning.models.tiger\n"
        "bad = [m for m in ('open3d', 'rerun', 'click', 'torch') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
