"""pytest plugin (``-p c_core_plugin``): run the frame-level driver tests against the C core.

tests/test_firmware.py runs tests/test_safety_rules.py and tests/test_driver_core.py with this plugin,
which swaps their ``DriverCore`` for :class:`bench.firmware.CDriverCore` (same frames, same times), so
every attack those tests reproduce is replayed against the C driver. ``SEA_CORE_LIB`` may name another
build of the core (a deliberately broken one, to show the tests reject it).
"""

import os

import bench.firmware as fw
import test_driver_core
import test_safety_rules

if os.environ.get("SEA_CORE_LIB"):
    fw.BUILD_LIB_OVERRIDE = os.environ["SEA_CORE_LIB"]
test_driver_core.DriverCore = fw.CDriverCore
test_safety_rules.DriverCore = fw.CDriverCore
