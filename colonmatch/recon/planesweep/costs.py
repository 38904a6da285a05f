"""The aggregated cost of one plane: the views warped onto it, summed, box-filtered."""

from __future__ import annotations

import copy
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence

import cv2
import numpy as np

from colonmatch.recon.planesweep.geometry import GEOMETRY_PLANES, PlaneGeometry, plane_geometry
from colonmatch.recon.planesweep.operands import ZNCC_SCALE, ZNCC_ZERO, CostName, Operands
from colonmatch.recon.planesweep.warps import WARP_FLAGS, derotate_view


class PlaneCost:
    """The aggregated cost of one plane, ``(p, cost_out, count_out)``; its buffers are its
    own, so that each thread works on a :meth:`copy`."""

    def __init__(self, ref: Operands, views: Sequence[Operands], K, T_view_ref, depths, *,
                 cost: CostName, window: int):
        h, w = ref.as_ref.shape
        self.shape, self.depths, self.cost, self.window = (h, w), np.asarray(depths), cost, window
        # Views are warped as uint8 where they can be: OpenCV's fixed-point bilinear warp of
        # 8-bit images runs about twice as fast as its float32 one, and the warps are most
        # of the sweep's time. The sums (S, Q) stay float32.
        self.prep = [v.as_view for v in views]
        if len({p.dtype for p in self.prep}) > 1:
            self.prep = [p.astype(np.float32) for p in self.prep]
        self.ref_img = ref.as_ref
        self.zero = ZNCC_ZERO if cost == "zncc" else 0
        self.ref_sq = self.ref_img * self.ref_img
        # ZNCC sums its uint8 views in uint16 (exact, as the float32 sums of integers are;
        # numpy's uint16 += uint8 beats OpenCV's float32 accumulate and halves the traffic),
        # turned to float32 once per plane.
        self.sum16 = (cost == "zncc" and all(v.dtype == np.uint8 for v in self.prep)
                      and 255 * len(self.prep) <= np.iinfo(np.uint16).max)
        # H(d) = K R K⁻¹ + K t e_zᵀ K⁻¹ / d for every view at once.
        K_inv = np.linalg.inv(K)
        Kt = T_view_ref[:, :3, 3] @ K.T                                  # (V, 3) K t
        self.A = np.einsum("ij,vjk,kl->vil", K, T_view_ref[:, :3, :3], K_inv)
        self.B = np.einsum("vi,l->vil", Kt, K_inv[2])
        self.geometry: PlaneGeometry | None = None
        # Shared by the copies that sweep in other threads: the batches of planes are fixed
        # (multiples of GEOMETRY_PLANES), so that a batch where two runs of planes meet is
        # made once, not by both.
        self._shared_geometry = _SharedBatches(self._make_geometry)
        self.derot = [derotate_view(img, A_v, b, 1.0 / self.depths, (w, h), self.zero)
                      for img, A_v, b in zip(self.prep, self.A, Kt, strict=True)]
        self._buffers()

    def _buffers(self) -> None:
        h, w = self.shape
        self.ones = np.ones((h, w), np.uint8)
        self.warped = np.empty((h, w), self.prep[0].dtype if self.prep else np.float32)
        self.quad_mask = np.empty((h, w), np.uint8)
        self.S, self.Q, self.Nf = (np.empty((h, w), np.float32) for _ in range(3))
        self.S16 = np.empty((h, w), np.uint16) if self.sum16 else None

    def copy(self) -> PlaneCost:
        """Shares the prepared views; has buffers of its own."""
        other = copy.copy(self)
        other._buffers()
        other.geometry = None
        return other

    def _make_geometry(self, batch: int) -> PlaneGeometry:
        h, w = self.shape
        first = batch * GEOMETRY_PLANES
        return plane_geometry(self.A, self.B, self.depths[first:first + GEOMETRY_PLANES], first,
                              w, h, count=self.cost == "zncc")

    def _geometry_of(self, p: int) -> tuple[PlaneGeometry, int]:
        g = self.geometry
        if g is None or not g.first <= p < g.first + len(g.Hs):
            g = self.geometry = self._shared_geometry.get(p // GEOMETRY_PLANES)
        return g, p - g.first

    def __call__(self, p: int, c_out: np.ndarray, N: np.ndarray) -> None:
        S, Q, Nf = self.S, self.Q, self.Nf
        if self.sum16:
            self.S16.fill(0)
        elif self.cost == "zncc":
            S.fill(0.0)
        else:
            # The reference is view 0 of eq. 1: it starts the sums.
            np.copyto(S, self.ref_img)
            np.copyto(Q, self.ref_sq)
        self._view_sums(p, N)
        np.copyto(Nf, N)
        win = (self.window, self.window)
        if self.cost == "zncc":
            # 1 − mean_i ZNCC(ref, view_i) ≈ 1 − box(Î_ref · Σ_i Î_i) / (N − 1), with
            # Σ_i Î_i = S / ZNCC_SCALE undoing the quantisation (S holds q − ZNCC_ZERO).
            cv2.subtract(Nf, 1.0, dst=Nf)
            cv2.multiply(S, self.ref_img, dst=S, scale=1.0 / ZNCC_SCALE)
            cv2.max(Nf, 1.0, dst=Nf)
            cv2.divide(S, Nf, dst=S)
            cv2.boxFilter(S, -1, win, dst=c_out, normalize=True, borderType=cv2.BORDER_REFLECT)
            cv2.subtract(1.0, c_out, dst=c_out)
        else:
            # eq. 1–2: ζ = (1/N) Σ I_i² − sᵀs, s = (1/N) Σ I_i.
            cv2.divide(S, Nf, dst=S)
            cv2.divide(Q, Nf, dst=Q)
            cv2.multiply(S, S, dst=S)
            cv2.subtract(Q, S, dst=Q)
            cv2.boxFilter(Q, -1, win, dst=c_out, normalize=True, borderType=cv2.BORDER_REFLECT)

    def _view_sums(self, p: int, N: np.ndarray) -> None:
        """Add the views' warps on plane p to S (and Q); N gets the views that see each pixel."""
        h, w = self.shape
        S, Q, warped, quad_mask = self.S, self.Q, self.warped, self.quad_mask
        g, i = self._geometry_of(p)
        Hs, covers, quad_ok, quads16 = g.Hs[i], g.covers[i], g.quad_ok[i], g.quads16[i]
        # ZNCC sums every view over the whole image: outside its footprint a view reads the
        # quantised zero, which adds nothing, and a sample on the footprint's rim, blended
        # with it, only weakens that view's correlation there. The count of views that see
        # each pixel comes from the footprints' outlines (far cheaper than a mask per view).
        # The variance cannot take that: an uncounted rim sample makes it negative, a false
        # best plane; it sums each partial view under its exact footprint mask.
        masked = self.cost != "zncc"
        if masked:
            np.copyto(N, 1 + int(np.count_nonzero(covers)))
        else:
            np.copyto(N, g.counts[i])
        for v, (img, H) in enumerate(zip(self.prep, Hs, strict=True)):
            if self.derot[v] is not None:
                self.derot[v].warp(p, warped)
            else:
                cv2.warpPerspective(img, H, (w, h), dst=warped, flags=WARP_FLAGS,
                                    borderMode=cv2.BORDER_CONSTANT, borderValue=self.zero)
            mask = None
            if not covers[v] and (masked or not quad_ok[v]):
                if not quad_ok[v]:   # the footprint wraps behind the reference camera
                    cv2.warpPerspective(self.ones, H, (w, h), dst=quad_mask,
                                        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                        borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                else:
                    quad_mask.fill(0)
                    cv2.fillConvexPoly(quad_mask, quads16[v], 1, lineType=cv2.LINE_8, shift=4)
                cv2.add(N, quad_mask, dst=N)
                mask = quad_mask if masked else None
            if self.sum16:
                np.add(self.S16, warped, out=self.S16)
            else:
                cv2.accumulate(warped, S, mask=mask)
            if masked:
                cv2.accumulateSquare(warped, Q, mask=mask)
        if self.sum16:    # every view read the quantised zero where it does not see
            np.subtract(self.S16, np.float32(ZNCC_ZERO * len(self.prep)), out=S,
                        dtype=np.float32)
        elif not masked:
            cv2.subtract(S, float(ZNCC_ZERO * len(self.prep)), dst=S)


class _SharedBatches:
    """Geometry batches made on first use, each once, for the threads that share them; the
    few most recent are kept (each thread holds on to the one it is working in)."""

    def __init__(self, make: Callable[[int], PlaneGeometry], keep: int = 4):
        self._make, self._keep = make, keep
        self._lock = threading.Lock()
        self._batches: OrderedDict[int, PlaneGeometry | threading.Event] = OrderedDict()

    def get(self, batch: int) -> PlaneGeometry:
        while True:
            with self._lock:
                entry = self._batches.get(batch)
                if entry is None:
                    ready = self._batches[batch] = threading.Event()
                    break
                self._batches.move_to_end(batch)
            if isinstance(entry, threading.Event):
                entry.wait()        # another thread is making it
                continue
            return entry
        try:
            g = self._make(batch)
        except BaseException:
            with self._lock:
                del self._batches[batch]
            ready.set()
            raise
        with self._lock:
            self._batches[batch] = g
            while len(self._batches) > self._keep:
                oldest = next(iter(self._batches))
                if isinstance(self._batches[oldest], threading.Event):
                    break
                del self._batches[oldest]
        ready.set()
        return g
