"""Everything that touches ``velodyne_decoder``: raw ``velodyne_msgs/VelodyneScan`` packets into
clouds (VLP-16 / Puck LITE).

A VelodyneScan message holds one revolution's 1206-byte UDP payloads. Byte 1204 of each payload
is the return mode (0x37 strongest, 0x38 last, 0x39 dual) and byte 1205 the product id (0x22:
VLP-16 and Puck LITE, which share optics and firing timing). velodyne-decoder does the
azimuth interpolation, firing timing and dual-return bookkeeping (in dual mode both returns
are kept, a return the two share once, with ``return_type`` saying which).

**Decision — vertical offsets:** each VLP-16 laser's optical centre sits a few millimetres
above or below the sensor origin (the vertical corrections of the VLP-16 manual, 0.7–11.2 mm).
velodyne-decoder 3.1 places every laser at the origin (its ``vert_offset_correction`` left no
trace on this model, measured); the maintained nebula driver raises the beams above the
horizon and lowers those below it by those amounts. We add the same offsets along z, so that a
decoded cloud matches nebula's to the millimetre (tests/test_sources_real.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rmfcli.errors import BagError

PACKET_BYTES = 1206
PRODUCT_IDS = {
    0x21: "HDL-32E",
    0x22: "VLP-16 / Puck LITE",
    0x24: "Puck Hi-Res",
    0x28: "VLP-32C",
    0x31: "Velarray",
    0xA1: "VLS-128",
}
SUPPORTED_PRODUCTS = (0x22,)
RETURN_MODES = {0x37: "strongest", 0x38: "last", 0x39: "dual"}
# Metres along z of ring k (elevation −15° + 2k°), nebula's sign (module docstring).
VLP16_Z_OFFSET_M = (
    np.array(
        [-11.2, -9.7, -8.1, -6.6, -5.1, -3.7, -2.2, -0.7, 0.7, 2.2, 3.7, 5.1, 6.6, 8.1, 9.7, 11.2]
    )
    / 1000.0
).astype(np.float32)
# velodyne-decoder drops returns nearer than this; the VLP-16's own housing is within it.
MIN_RANGE_M = 0.3


def packet_model(data: npt.NDArray[np.uint8] | bytes) -> tuple[int, int]:
    """(product id, return mode byte) of one 1206-byte payload."""
    raw = bytes(data[1204:1206]) if len(data) >= PACKET_BYTES else b"\0\0"
    return raw[1], raw[0]


def describe_model(product: int, mode: int) -> dict[str, Any]:
    """What inspect reports of a packet stream."""
    return {
        "model": PRODUCT_IDS.get(product, f"unknown (product id 0x{product:02x})"),
        "product_id": product,
        "return_mode": RETURN_MODES.get(mode, f"unknown (0x{mode:02x})"),
        "supported": product in SUPPORTED_PRODUCTS,
    }


class VelodyneDecoder:
    """Decodes VelodyneScan messages of one topic (one sensor) into points and fields."""

    def __init__(self, source: str) -> None:
        try:
            import velodyne_decoder as vd
        except ImportError as err:
            raise BagError(
                f"{source}: raw Velodyne packets need the velodyne-decoder package "
                "(pip install 'rmfcli[sources]')"
            ) from err
        self._vd = vd
        self._source = source
        self._decoder: Any = None

    def decode(
        self, msg: Any
    ) -> tuple[npt.NDArray[np.float32], dict[str, npt.NDArray[Any]], dict[str, Any]]:
        """One VelodyneScan message.

        Returns:
            points (N, 3) float32, metres, sensor frame (x forward, y left, z up); fields
            ``intensity`` (float32), ``ring`` (uint16, 0 = lowest beam), ``time`` (float32,
            seconds relative to the scan stamp), ``return_type`` (uint8, velodyne-decoder's
            flags); and the model description.

        Raises:
            BagError: no packets, a payload that is not 1206 bytes, or a model other than
                VLP-16 / Puck LITE.
        """
        vd = self._vd
        packets = list(msg.packets)
        if not packets:
            empty = np.empty((0, 3), np.float32)
            return empty, {}, describe_model(0x22, 0)
        data0 = np.asarray(packets[0].data, dtype=np.uint8)
        if len(data0) != PACKET_BYTES:
            raise BagError(
                f"{self._source}: a Velodyne packet of {len(data0)} bytes, not {PACKET_BYTES}"
            )
        product, mode = packet_model(data0)
        model = describe_model(product, mode)
        if not model["supported"]:
            raise BagError(
                f"{self._source}: Velodyne packets of a {model['model']}; rmfcli decodes "
                "VLP-16 / Puck LITE packets only"
            )
        if self._decoder is None:
            self._decoder = vd.ScanDecoder(vd.Config(model=vd.Model.VLP16, min_range=MIN_RANGE_M))
        # bytes, not the numpy array: the binding converts a sequence element by element
        # (≈ 20 ms a revolution) but takes a bytes object at once (≈ 2 ms).
        vec = vd.PacketVector(
            [
                vd.VelodynePacket(
                    int(p.stamp.sec) + int(p.stamp.nanosec) * 1e-9,
                    np.asarray(p.data, dtype=np.uint8).tobytes(),
                )
                for p in packets
            ]
        )
        try:
            _, arr = self._decoder.decode(vec)
        except Exception as err:  # the binding raises RuntimeError / ValueError on bad bytes
            raise BagError(f"{self._source}: cannot decode the Velodyne packets ({err})") from err
        arr = np.asarray(arr, dtype=np.float32).reshape(-1, 8)
        ring = arr[:, 6].astype(np.uint16)
        points = np.ascontiguousarray(arr[:, :3])
        points[:, 2] += VLP16_Z_OFFSET_M[np.minimum(ring, 15)]
        fields: dict[str, npt.NDArray[Any]] = {
            "intensity": arr[:, 3].copy(),
            "ring": ring,
            "time": arr[:, 4].copy(),
            "return_type": arr[:, 7].astype(np.uint8),
        }
        return points, fields, model
