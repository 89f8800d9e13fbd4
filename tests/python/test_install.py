"""The README's install command: `cmake --install build --component python` puts a
package that Debian's python3 imports from its site directory (here under a DESTDIR)."""
import os
import subprocess
import sys
import sysconfig

from conftest import ROOT


def test_install_component(tmp_path):
    build = os.environ.get("NEMO_BUILD_DIR", os.path.join(ROOT, "build"))
    subprocess.run(["cmake", "--install", build, "--component", "python"], check=True,
                   capture_output=True, env=dict(os.environ, DESTDIR=str(tmp_path)))
    site = str(tmp_path) + sysconfig.get_path("platlib")
    files = sorted(os.listdir(os.path.join(site, "nemo_cpp")))
    assert files == sorted(["__init__.py", "_core" + sysconfig.get_config_var("EXT_SUFFIX"),
                            "model.py", "utils.py", "visualization.py", "_torch.py", "_nemo_pt.py",
                            "_checkpoint.py", "_safe_pickle.py", "_safetensors_io.py",
                            "_convert_checkpoint.py", "_atomic_write.py", "distributed.py"])
    code = "import nemo_cpp; print(nemo_cpp.__file__); print(nemo_cpp.Model.from_checkpoint)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         cwd=str(tmp_path), env=dict(os.environ, PYTHONPATH=site)).stdout
    assert out.startswith(os.path.join(site, "nemo_cpp", "__init__.py"))
