"""Optional dependencies of some commands: a one-line error naming the install command."""

import importlib

from so3pose.errors import So3poseError

ONNX_PACKAGES = ("onnx", "onnxruntime")
"""What ``so3pose export`` and ``--backend onnx`` need (the ``export`` extra of the package)."""
ONNX_INSTALL = 'pip install -e ".[export]"'
"""The install command of :data:`ONNX_PACKAGES` from a source checkout."""


def missing(packages: tuple[str, ...]) -> list[str]:
    """The packages of ``packages`` that cannot be imported (importing the others)."""
    out = []
    for name in packages:
        try:
            importlib.import_module(name)
        except ImportError:
            out.append(name)
    return out


def require_onnx(what: str, packages: tuple[str, ...] = ONNX_PACKAGES) -> None:
    """Raise :class:`So3poseError` unless ``packages`` (default onnx and onnxruntime) import;
    ``what``: who needs them (e.g. ``"--backend onnx"``)."""
    absent = missing(packages)
    if absent:
        raise So3poseError(
            f"{what} needs {' and '.join(absent)}, not installed here: {ONNX_INSTALL}"
        )
