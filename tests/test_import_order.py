"""Rendering, then importing torchvision (which pulls in triton), must not crash the process."""

import subprocess
import sys


def test_torchvision_after_a_gl_context_does_not_segfault():
    code = (
        "from pi2vec_domains.metaworld.envs import EnvConfig, MetaworldEnv\n"
        "env = MetaworldEnv(EnvConfig(resolution=16, cameras=('corner',)), render=True)\n"
        "env.reset(0); env.render()\n"
        "import torchvision.ops\n"
        "env.close(); print('alive')\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "alive" in result.stdout, result.stderr[-2000:]
