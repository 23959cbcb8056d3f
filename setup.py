"""Build hook only (metadata and dependencies are in pyproject.toml).

The bundled synthetic measurements live at the repository's top level (data_synthetic/), outside
any package, so setuptools' package data cannot reach them. This build_py copies their data files
into the wheel as fitting/data_synthetic/, where ``fitting demo`` (fitting.cli.DATA) finds them
however the package is installed; a checkout or an editable install reads the top-level folder.
"""
import pathlib
import shutil

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = pathlib.Path(__file__).resolve().parent
BUNDLED = {"data_synthetic": "fitting/data_synthetic"}  # repository folder -> folder in the wheel
DATA_SUFFIXES = (".csv", ".json", ".toml")  # the data; the scripts that made them stay in the repository


class BuildPyWithData(build_py):
    def run(self):
        super().run()
        for source, target in BUNDLED.items():
            dest = pathlib.Path(self.build_lib) / target
            dest.mkdir(parents=True, exist_ok=True)
            for f in sorted((ROOT / source).iterdir()):
                if f.suffix in DATA_SUFFIXES:
                    shutil.copy2(f, dest / f.name)


setup(cmdclass={"build_py": BuildPyWithData})
