#!/usr/bin/env python3
"""Peak resident memory of `medsurf run` per stage and phase (issue 16, "Memory").

Runs `medsurf run INPUT -o OUTPUT` on a pseudo-terminal, so the CLI draws its progress
line (stage, phase: e.g. `smooth guard`, `decimate protect`), reads that line as it
changes and samples the process's VmRSS from /proc every 0.5 s. Prints, per stage/phase
in order of appearance, its time span and the largest RSS seen in it, then the overall
sampled peak (a sample, so at most GNU time's exact peak; quote both).

Usage: python3 benches/rss_phases.py target/release/medsurf INPUT.nii.gz OUT.vtm
(Linux only; standard library only.)
"""

import os
import pty
import re
import select
import sys
import time


def rss_mib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS"):
                    return int(line.split()[1]) // 1024
    except OSError:
        return -1
    return -1


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    binary, inp, out = sys.argv[1:4]
    pid, fd = pty.fork()
    if pid == 0:
        os.execv(binary, [binary, "run", inp, "-o", out])
    t0 = time.time()
    buf = ""
    state = ""
    samples = []
    while True:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                data = os.read(fd, 65536).decode("utf8", "replace")
            except OSError:
                break
            if not data:
                break
            buf = (buf + data)[-4000:]
            text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", buf)
            for line in reversed(re.split(r"[\r\n]", text)):
                m = re.match(r"\s*([a-z]+) (?:\S+ )?(.*?)\s*\[", line)
                if m and not line.lstrip().startswith("label"):
                    phase = re.sub(r"\d+/\d+ ", "", m.group(2)).strip()
                    state = f"{m.group(1)} {phase}".strip()
                    break
        mib = rss_mib(pid)
        if mib < 0:
            break
        samples.append((time.time() - t0, mib, state))
    _, status = os.waitpid(pid, 0)
    spans = {}
    for t, mib, s in samples:
        a = spans.setdefault(s, [t, t, 0])
        a[1] = t
        a[2] = max(a[2], mib)
    for s, (a, b, mib) in spans.items():
        print(f"{a:7.1f}-{b:7.1f} s  max {mib:6d} MiB  {s}")
    if samples:
        t, mib, s = max(samples, key=lambda x: x[1])
        print(f"sampled peak {mib} MiB at {t:.1f} s ({s}); wall {samples[-1][0]:.1f} s")
    sys.exit(os.waitstatus_to_exitcode(status) if hasattr(os, "waitstatus_to_exitcode") else 0)


if __name__ == "__main__":
    main()
