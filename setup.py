"""Maps the repository's top-level folders onto import names that cannot collide in site-packages.

The folders are named as the design card says (export/, server/, evaluation/); installed,
they are the packages diffnav_export, diffnav_server and diffnav_eval. Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

ROOTS = {
    "diffnav": "diffnav",
    "diffnav_export": "export",
    "diffnav_server": "server",
    "diffnav_eval": "evaluation",
}
PACKAGES = [name for name in ROOTS] + [
    f"{name}.{sub}" for name, folder in ROOTS.items() for sub in find_packages(folder)
]

setup(package_dir=ROOTS, packages=PACKAGES)
