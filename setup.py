"""The package layout; everything else (metadata, dependencies, tools) is in pyproject.toml.

The data folders stay at the repository's top level (the design card) and are
shipped inside the wheel as data-only packages ``ego_sim/_data/<folder>``, where
an installed ego_sim finds them (``ego_sim.paths``). A checkout, editable
install included, reads them where they are.
"""

from setuptools import find_namespace_packages, setup

# folder at the top level -> the files of it that are shipped
DATA = {
    "rules": ["*.pl", "*.toml"],  # programs and their vocabularies
    "sumo_net": ["*.xml", "README.md"],
    "campaigns": ["*.toml"],
}

setup(
    packages=[*find_namespace_packages(include=["ego_sim", "ego_sim.*"]), *(f"ego_sim._data.{d}" for d in DATA)],
    package_dir={f"ego_sim._data.{d}": d for d in DATA},
    package_data={f"ego_sim._data.{d}": files for d, files in DATA.items()},
)
