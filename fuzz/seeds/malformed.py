"""Writes damaged variants of the tiny phantom files (the malformed-input cases of
tests/malformed.rs and tests/nifti_malformed.rs, in small) into the seed folder given
as argv[1] (which already holds nifti/tiny.nii, nifti/tiny.nii.gz, dicom/tiny_ct.dcm,
dicom/tiny_seg.dcm). Standard library only."""
import struct
import sys

root = sys.argv[1]
n, d = root + "/nifti/", root + "/dicom/"
b = open(n + "tiny.nii", "rb").read()
g = open(n + "tiny.nii.gz", "rb").read()


def damaged(name, fmt, off, *vals):
    x = bytearray(b)
    struct.pack_into(fmt, x, off, *vals)
    open(n + name, "wb").write(x)


open(n + "mal_trunc.nii.gz", "wb").write(g[: len(g) // 2])
open(n + "mal_trunc.nii", "wb").write(b[:400])
damaged("mal_dims.nii", "<8h", 40, 3, 10000, 10000, 10000, 1, 1, 1, 1)
damaged("mal_4d.nii", "<8h", 40, 4, 6, 5, 4, 3, 1, 1, 1)
damaged("mal_voxoff.nii", "<f", 108, 1e9)
damaged("mal_dtype.nii", "<h", 70, 32)
damaged("mal_srow.nii", "<f", 280, float("nan"))
c = open(d + "tiny_ct.dcm", "rb").read()
open(d + "mal_trunc.dcm", "wb").write(c[: len(c) * 2 // 3])
s = open(d + "tiny_seg.dcm", "rb").read()
open(d + "mal_trunc_seg.dcm", "wb").write(s[:-40])
