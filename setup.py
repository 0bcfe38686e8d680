"""Maps the fixed source folders into the ``v2g`` namespace (architecture.md section 2).

``adapters/`` installs as ``v2g.adapters`` and ``reference_pipelines/`` as ``v2g.reference_pipelines``; a top-level
``adapters`` package would clash with an unrelated PyPI distribution.
"""

from setuptools import find_packages, setup

_MAPPED = {"v2g.adapters": "adapters", "v2g.reference_pipelines": "reference_pipelines"}


def _packages() -> list[str]:
    packages = ["v2g", *(f"v2g.{p}" for p in find_packages("v2g"))]
    for name, folder in _MAPPED.items():
        packages += [name, *(f"{name}.{p}" for p in find_packages(folder))]
    return packages


setup(
    packages=_packages(),
    package_dir={"v2g": "v2g", **_MAPPED},
    package_data={"v2g": ["py.typed"], "v2g.reference_pipelines": ["**/*.json", "**/*.yaml"]},
    include_package_data=False,
)
