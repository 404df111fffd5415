"""Package layout for setuptools.

The repository keeps the folders named as DESIGN.md asks (``taskmon/`` core,
``plugins/`` detector families, ``tasks/`` task models) while installing them
under import names that cannot collide with other projects: ``plugins/`` is
the import package ``taskmon_plugins`` and ``tasks/`` is ``taskmon_tasks``.
Sub-packages are found here so a new plugin needs no edit to this file.
"""

from setuptools import find_packages, setup


def _mapped(folder: str, name: str) -> list[str]:
    found = find_packages(where=folder)
    return [name] + [f"{name}.{sub}" for sub in found]


setup(
    packages=find_packages(include=["taskmon", "taskmon.*"])
    + _mapped("plugins", "taskmon_plugins")
    + ["taskmon_tasks", "taskmon_tasks.bag_mappings"],
    package_dir={"taskmon_plugins": "plugins", "taskmon_tasks": "tasks"},
    package_data={
        "taskmon": ["robot/urdf/*.urdf", "schemas/*.json", "report/*.html", "py.typed"],
        "taskmon_tasks": ["*.yaml"],
        "taskmon_tasks.bag_mappings": ["*.yaml"],
    },
)
