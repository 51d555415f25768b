"""graspd's client SDK (sdk, cli, wire, render, ...): numpy, grpcio and protobuf only."""

import sys

from graspd.core import camera, discretisation, files, grasp_set, gripper, plane, workspace

# The core modules lived here before graspd.core: their old paths (graspd.client.grasp_set, ...)
# are aliases of the very same modules, so users' imports and pickles keep working.
for _module in (camera, discretisation, files, grasp_set, gripper, plane, workspace):
    sys.modules[f"{__name__}.{_module.__name__.rpartition('.')[2]}"] = _module
del _module
