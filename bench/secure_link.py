"""Cost of the authenticated link per frame: seal and open of command and feedback
frames (ChaCha20-Poly1305, header as associated data, replay window) against the
unauthenticated encode/decode (CRC-32), medians of 5 batches in one process. Prints JSON.

Usage: ``.venv/bin/python bench/secure_link.py [--frames 20000]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

from hydrohaptic.runtime.protocol import Command, Feedback, HelloAck, decode, encode
from hydrohaptic.runtime.secure import SecureChannel, generate_key


def _per_call_us(fn: Callable[[int], object], n: int) -> float:
    per = []
    base = 0
    for _ in range(5):
        t0 = time.perf_counter()
        for i in range(n):
            fn(base + i)
        per.append((time.perf_counter() - t0) / n * 1e6)
        base += n
    return statistics.median(per)


def _measure(msg: object, tx: SecureChannel, rx: SecureChannel, n: int) -> dict[str, float]:
    """Seal/open of ``msg`` from ``tx`` to ``rx`` and the plain encode/decode, us."""
    sealed = [tx.seal(msg, session=1, seq=i + 1, t=0.0, counter=i)  # type: ignore[arg-type]
              for i in range(5 * n)]
    plain = encode(msg, session=1, seq=1, t=0.0, counter=0)  # type: ignore[arg-type]
    return {
        "bytes_sealed": len(sealed[0]), "bytes_plain": len(plain),
        "seal_us": _per_call_us(lambda i: tx.seal(msg, session=1, seq=10**6 + i, t=0.0,  # type: ignore[arg-type]
                                                  counter=i), n),
        "open_us": _per_call_us(lambda i: rx.open(sealed[i]), n),
        "encode_us": _per_call_us(lambda i: encode(msg, session=1, seq=i, t=0.0,  # type: ignore[arg-type]
                                                   counter=i), n),
        "decode_us": _per_call_us(lambda i: decode(plain), n),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20000)
    n = ap.parse_args().frames
    key = generate_key()
    op, mach = SecureChannel(key, "operator"), SecureChannel(key, "machine")
    nonce_m = mach.pair(op.start_pairing())
    op.finish_pairing(HelloAck("m", 4, 100.0, op.nonce_o, nonce_m))
    cmd = Command(v=(0.1, 0.0, -0.2), handle=(0.2, 0.0, -0.4), enable=True)
    fb = Feedback(state=1, f_e=(1.0, 2.0, -3e4), force_source=0, p_tip=(6.0, 0.0, 1.2),
                  q=(0.0, 0.5, -1.6, -1.0), u=(0.0, 0.1, -0.2, 0.05), echo_t=1.0)
    out: dict[str, object] = {"frames_per_batch": n, "load_average": list(os.getloadavg())}
    for name, msg, tx, rx in (("command", cmd, op, mach), ("feedback", fb, mach, op)):
        out[name] = _measure(msg, tx, rx, n)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
