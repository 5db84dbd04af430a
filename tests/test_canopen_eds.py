"""The shipped EDS files: valid for the `canopen` library, with the objects the rig's devices
speak (docs/can.md, "CANopen objects")."""

from __future__ import annotations

import canopen
import pytest
from cdrpr.config import config_path

COMMON = (0x1000, 0x1001, 0x1005, 0x1006, 0x1016, 0x1017, 0x1018, 0x1019)
PROFILES = {
    "drive_cia402.eds": (0x0192, (0x603F, 0x6040, 0x6041, 0x6060, 0x6061, 0x6071, 0x6076,
                                  0x6077, 0x60C2, 0x6502, 0x1400, 0x1600, 0x1800, 0x1A00)),
    "encoder_cia406.eds": (0x0196, (0x6003, 0x6004, 0x6200, 0x1800, 0x1A00)),
    "tension_cia404.eds": (0x0194, (0x6131, 0x6132, 0x9130, 0x1800, 0x1A00)),
}


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_eds_loads_with_the_profile_objects(name: str) -> None:
    od = canopen.import_od(str(config_path(name)), 0x15)
    profile, objects = PROFILES[name]
    for index in COMMON + objects:
        assert index in od, f"{name}: 0x{index:04X} missing"
    assert od[0x1000].default & 0xFFFF == profile
    ident = od[0x1018]
    assert [ident[i].name for i in (1, 2, 3, 4)] == [
        "Vendor-ID", "Product code", "Revision number", "Serial number"]
    assert ident[1].default == od.device_information.vendor_number
    assert ident[2].default == od.device_information.product_number
    # $NODEID is resolved, and the PDOs start invalid (bit 31) until a master enables them
    assert od[0x1800][1].default == 0x80000180 + 0x15
    assert od[0x1017].default > 0


def test_profile_data_types() -> None:
    drive = canopen.import_od(str(config_path("drive_cia402.eds")), 1)
    assert (drive[0x6040].data_type, drive[0x6041].data_type) == (
        canopen.objectdictionary.UNSIGNED16, canopen.objectdictionary.UNSIGNED16)
    assert drive[0x6071].data_type == canopen.objectdictionary.INTEGER16
    assert drive[0x6060].data_type == canopen.objectdictionary.INTEGER8
    assert drive[0x6502].default & (1 << 9)           # cyclic synchronous torque supported
    assert drive[0x1600][1].default == 0x60400010     # controlword, 16 bit
    enc = canopen.import_od(str(config_path("encoder_cia406.eds")), 0x11)
    assert enc[0x6004].data_type == canopen.objectdictionary.UNSIGNED32
    assert enc[0x6004].pdo_mappable
    assert enc[0x1A00][1].default == 0x60040020
    ten = canopen.import_od(str(config_path("tension_cia404.eds")), 0x21)
    assert ten[0x9130][1].data_type == canopen.objectdictionary.INTEGER32
    assert ten[0x6132][1].data_type == canopen.objectdictionary.UNSIGNED8
