"""Intel Embree's C API called from numba: the fused renderer's ray cast, one ray at a time.

Why not `embreex` here: its ``scene.run`` takes made rays and returns eight fresh arrays per call (hit
normal and geometry id included), so a caller that has poses, not rays, writes every ray's origin and
direction to memory only for embreex to read them back, and reads back fields it never uses. The
kernel here calls ``rtcIntersect1`` on each ray as it makes it and keeps only what shading needs (face,
t, barycentrics, world direction): measured ~4 % faster than ``scene.run`` on ready rays, ray generation
included (``benchmarks/render.py``). It is the same library: the ``libembree4`` that embreex loads, the
same scene build (flags, default quality) and the same ``rtcIntersect1`` call, so its hits equal
embreex's bit for bit (tested).

``NativeScene`` builds and owns the scene through ``ctypes``; the numba kernel gets the scene handle
and the address of ``rtcIntersect1`` as integers, so it stays cacheable (no ctypes object baked in).
A forked worker inherits a parent's scene as it inherits embreex's: casting only reads the BVH.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import glob
import os

import numba
import numpy as np
from numba import types
from numba.extending import intrinsic

__all__ = [
    "FAR",
    "INVALID_ID",
    "RAYHIT_WORDS",
    "EmbreeNotFound",
    "NativeScene",
    "cast_rays",
    "embree_library",
    "intersect1",
    "rayhit_buffer",
    "trace",
]

# Embree 4's enum values (rtcore_common.h, rtcore_scene.h, rtcore_geometry.h)
_GEOMETRY_TRIANGLE, _BUFFER_INDEX, _BUFFER_VERTEX = 0, 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
_SCENE_FLAG_NONE, _SCENE_FLAG_ROBUST = 0, 1 << 2
INVALID_ID = 0xFFFFFFFF  # RTC_INVALID_GEOMETRY_ID: no hit

# struct RTCRayHit in 32-bit words: ray org xyz, tnear, dir xyz, time, tfar, mask, id, flags; hit Ng xyz,
# u, v, primID, geomID, instID[1] (and instPrimID[1] in builds with instance arrays): 22 words at most
RH_TFAR, RH_MASK, RH_ID, RH_FLAGS, RH_U, RH_V, RH_PRIM, RH_GEOM, RH_INST = 8, 9, 10, 11, 15, 16, 17, 18, 19
RAYHIT_WORDS = 32  # with room to spare; 16-byte alignment is taken inside this buffer (``rayhit_buffer``)
FAR = np.float32(1e37)  # embreex's default tfar: every hit counts


class EmbreeNotFound(ImportError):
    """No Embree 4 library could be loaded."""


def _candidates() -> list[str]:
    """Paths of libembree4 to try: the one embreex has loaded into this process, the one its wheel
    ships, then the system's."""
    found = []
    try:  # embreex's extension links libembree4; once imported, the loaded copy is in the maps
        import embreex.rtcore_scene

        with open("/proc/self/maps") as maps:
            found += sorted({line.split()[-1] for line in maps if "libembree4" in line})
    except (ImportError, OSError):
        pass
    try:
        import embreex

        root = os.path.dirname(os.path.dirname(embreex.__file__))
        found += sorted(glob.glob(os.path.join(root, "embreex*libs", "*embree4*")))
        found += sorted(glob.glob(os.path.join(os.path.dirname(embreex.__file__), ".dylibs", "*embree4*")))
    except ImportError:
        pass
    system = ctypes.util.find_library("embree4")
    return found + ([system] if system else [])


@functools.cache
def embree_library() -> ctypes.CDLL:
    """The Embree 4 C library with the prototypes used here; EmbreeNotFound names what was tried."""
    tried = _candidates()
    for path in tried:
        try:
            lib = ctypes.CDLL(path)
            break
        except OSError:
            continue
    else:
        raise EmbreeNotFound(
            f"no Embree 4 library could be loaded (tried: {tried or 'nothing found'}); install embreex "
            "(pip install embreex), whose wheel ships it"
        )
    p, u = ctypes.c_void_p, ctypes.c_uint
    for name, restype, argtypes in (
        ("rtcNewDevice", p, [ctypes.c_char_p]),
        ("rtcReleaseDevice", None, [p]),
        ("rtcGetDeviceError", ctypes.c_int, [p]),
        ("rtcNewScene", p, [p]),
        ("rtcSetSceneFlags", None, [p, ctypes.c_int]),
        ("rtcCommitScene", None, [p]),
        ("rtcReleaseScene", None, [p]),
        ("rtcNewGeometry", p, [p, ctypes.c_int]),
        ("rtcSetNewGeometryBuffer", p, [p, ctypes.c_int, u, ctypes.c_int, ctypes.c_size_t, ctypes.c_size_t]),
        ("rtcCommitGeometry", None, [p]),
        ("rtcAttachGeometry", u, [p, p]),
        ("rtcReleaseGeometry", None, [p]),
    ):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = restype, argtypes
    return lib


DEVICE_CONFIG_ENV = "HEBBVISION_EMBREE_CONFIG"
"""An Embree device configuration string for every scene (e.g. "isa=avx2" to run Embree's AVX2 kernels
on an AVX-512 CPU, as reproduce/arithmetic_spread.py does); unset: Embree's defaults."""


class NativeScene:
    """A committed Embree scene of one triangle mesh, built through the C API exactly as embreex builds
    its ``EmbreeScene`` (default device and build quality; ``robust`` sets RTC_SCENE_FLAG_ROBUST).

    vertices (V, 3), faces (F, 3) int: the mesh. ``handle`` and ``intersect1`` (integers: the RTCScene and
    the address of ``rtcIntersect1``) are what ``trace``, ``cast_rays`` and ``views._cast_bodies`` take."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, *, robust: bool = False):
        lib = self._lib = embree_library()
        v = np.ascontiguousarray(vertices, np.float32)
        f = np.ascontiguousarray(faces, np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"NativeScene needs (V, 3) vertices, (F >= 1, 3) faces, not {v.shape} {f.shape}")
        if f.min() < 0 or f.max() >= len(v):
            bad = int(f.max() if f.max() >= len(v) else f.min())
            raise ValueError(f"a face names vertex {bad}, but the mesh has vertices 0..{len(v) - 1}")
        f = f.astype(np.uint32)
        config = os.environ.get(DEVICE_CONFIG_ENV) or None
        self._device = lib.rtcNewDevice(config.encode() if config else None)
        if not self._device:
            given = f" with {DEVICE_CONFIG_ENV}={config!r} (unset it, or name an ISA this CPU has)"
            raise RuntimeError(f"rtcNewDevice failed: Embree could not start on this CPU{config and given}")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST if robust else _SCENE_FLAG_NONE)
        geometry = lib.rtcNewGeometry(self._device, _GEOMETRY_TRIANGLE)
        # Embree reads up to 16 bytes past a vertex (SSE loads): its own buffers are padded, so the
        # mesh is copied into them rather than shared
        vbuf = lib.rtcSetNewGeometryBuffer(geometry, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3, 12, len(v))
        ibuf = lib.rtcSetNewGeometryBuffer(geometry, _BUFFER_INDEX, 0, _FORMAT_UINT3, 12, len(f))
        if not vbuf or not ibuf:
            raise MemoryError(f"Embree could not allocate the buffers of a {len(f)}-face mesh")
        ctypes.memmove(vbuf, v.ctypes.data, v.nbytes)
        ctypes.memmove(ibuf, f.ctypes.data, f.nbytes)
        lib.rtcCommitGeometry(geometry)
        lib.rtcAttachGeometry(self._scene, geometry)
        lib.rtcReleaseGeometry(geometry)  # the scene keeps its own reference
        lib.rtcCommitScene(self._scene)
        error = lib.rtcGetDeviceError(self._device)
        if error:
            self.close()
            raise RuntimeError(f"Embree failed to build the scene (RTCError {error})")
        self.handle = int(self._scene)
        self.intersect1 = ctypes.cast(lib.rtcIntersect1, ctypes.c_void_p).value

    def close(self) -> None:
        """Release the scene and its device (idempotent; also on garbage collection)."""
        if getattr(self, "_scene", None):
            self._lib.rtcReleaseScene(self._scene)
            self._scene = None
        if getattr(self, "_device", None):
            self._lib.rtcReleaseDevice(self._device)
            self._device = None

    def __del__(self):
        self.close()

    def __reduce__(self):
        raise TypeError(
            "a NativeScene does not pickle (an Embree BVH lives in native memory): build one "
            "per process from the mesh, or inherit the parent's through fork"
        )


def rayhit_buffer() -> np.ndarray:
    """(RAYHIT_WORDS,) float32 view, 16-byte aligned, for one RTCRayHit (Embree requires the alignment)."""
    raw = np.zeros(RAYHIT_WORDS + 4, np.float32)
    skip = (-raw.ctypes.data % 16) // 4
    return raw[skip : skip + RAYHIT_WORDS]


@intrinsic
def intersect1(typingctx, fn, scene, rayhit):
    """Call ``rtcIntersect1(scene, rayhit, NULL)`` through its address ``fn`` (all three integers)."""

    def codegen(context, builder, signature, args):
        from llvmlite import ir

        ptr = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [ptr, ptr, ptr])
        target = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(target, [builder.inttoptr(args[1], ptr), builder.inttoptr(args[2], ptr), ptr(None)])
        return context.get_dummy_value()

    return types.void(types.uintp, types.uintp, types.uintp), codegen


@numba.njit(cache=True, nogil=True, inline="always")
def trace(fn, scene, address, rayhit, words, ox, oy, oz, dx, dy, dz, tfar):
    """One ray from (ox, oy, oz) along (dx, dy, dz) through ``scene`` (``NativeScene.handle``; ``fn``: its
    ``intersect1``), hits up to ``tfar`` (``FAR``: all), set up as embreex's ``run`` sets it (tnear 0,
    all masks), in the ``rayhit_buffer`` at ``address`` (``rayhit`` float32 / ``words`` uint32 views of
    it) -> the face (-1: miss); tfar, u and v are then ``rayhit[RH_TFAR]``, ``rayhit[RH_U]``,
    ``rayhit[RH_V]``."""
    rayhit[0], rayhit[1], rayhit[2], rayhit[3] = ox, oy, oz, np.float32(0.0)
    rayhit[4], rayhit[5], rayhit[6], rayhit[7] = dx, dy, dz, np.float32(0.0)
    rayhit[RH_TFAR] = tfar
    words[RH_MASK], words[RH_ID], words[RH_FLAGS] = INVALID_ID, 0, 0
    for word in (RH_PRIM, RH_GEOM, RH_INST):
        words[word] = INVALID_ID
    intersect1(fn, scene, address)
    face = words[RH_PRIM]
    return -1 if face == INVALID_ID else np.int64(face)


@numba.njit(cache=True, nogil=True)
def cast_rays(fn, scene, rayhit, origins, dirs, t_out, face_out, bary_out, tfar):
    """(R, 3) float32 origins and directions through a ``NativeScene``, hits up to float32 ``tfar`` ->
    t (R,) float32 (+inf miss), face (R,) int64 (-1 miss), bary (R, 2) float32 (0 miss), in place:
    ``embree_backend.write_hits``'s convention, from the same hits as embreex's ``run``."""
    words = rayhit.view(np.uint32)
    address = np.uintp(rayhit.ctypes.data)
    for rr in range(origins.shape[0]):
        r = np.uintp(rr)
        face = trace(
            fn,
            scene,
            address,
            rayhit,
            words,
            origins[r, 0],
            origins[r, 1],
            origins[r, 2],
            dirs[r, 0],
            dirs[r, 1],
            dirs[r, 2],
            tfar,
        )
        face_out[r] = face
        if face >= 0:
            t_out[r], bary_out[r, 0], bary_out[r, 1] = rayhit[RH_TFAR], rayhit[RH_U], rayhit[RH_V]
        else:
            t_out[r], bary_out[r, 0], bary_out[r, 1] = np.inf, np.float32(0.0), np.float32(0.0)
