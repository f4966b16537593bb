"""setuptools' build backend, unchanged, minus one informational notice of editable installs.

The package's folders (core/, plugins/, tasks/, schemas/) are mapped onto ``actionbench.*``
(pyproject's ``package-dir``), so setuptools implements ``pip install -e .`` with a
meta-path finder and, every time, prints "Editable installation ... Please be careful with
folders in your working directory with the same name as your package". That notice is a
``setuptools.warnings.InformationOnly`` (not a problem found in the project: no folder here is
called ``actionbench``), and it is the only output of an otherwise quiet install. Every hook
is setuptools' own; ``build_editable`` only filters that one warning class. Regular builds
(``pip install .``, sdists, wheels) are untouched.
"""

from __future__ import annotations

import warnings

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F401,F403 (the PEP 517/660 hooks, as setuptools defines them)
from setuptools.warnings import InformationOnly


def build_editable(wheel_directory, config_settings=None, metadata_directory=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InformationOnly)
        return _setuptools.build_editable(wheel_directory, config_settings, metadata_directory)
