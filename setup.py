"""Ship the top-level ``zoo/`` and ``hyperparams/`` folders inside wheels as ``sb3_marlsec/_data/``.

Editable installs and source checkouts read the top-level folders directly; everything else is in
pyproject.toml.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

DATA_DIRS = ("zoo", "hyperparams")


class BuildPyWithData(build_py):
    def run(self):
        super().run()
        if self.editable_mode:
            return
        for name in DATA_DIRS:
            source = Path(name)
            if source.is_dir():
                target = Path(self.build_lib) / "sb3_marlsec" / "_data" / name
                shutil.rmtree(target, ignore_errors=True)
                shutil.copytree(source, target)


setup(cmdclass={"build_py": BuildPyWithData})
