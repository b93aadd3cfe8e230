"""NIfTI layouts medsurf's writer does not produce (NIfTI-2 sheared, big-endian scaled
qform-only, float64 with an extension, uint16 pixdim-only .gz), written with nibabel
into argv[1]/nifti."""
import sys

import nibabel as nib
import numpy as np

d = sys.argv[1] + "/nifti/"
a = (np.arange(5 * 4 * 3).reshape(5, 4, 3) % 3).astype(np.int16)
aff = np.array([[0.9, 0.1, 0, -3], [0, 1.2, 0.2, 4], [0.1, 0, 2, 5], [0, 0, 0, 1]])
nib.save(nib.Nifti2Image(a, aff), d + "n2_shear.nii")
be = nib.Nifti1Image(a.astype(">i2"), np.diag([1, 2, 3, 1]))
be.header["scl_slope"], be.header["scl_inter"] = 2, 1
be.set_sform(None, code=0)
be.set_qform(np.diag([-1, 2, 3, 1]), code=1)
nib.save(be, d + "be_qform_scaled.nii")
f = nib.Nifti1Image(np.random.RandomState(0).rand(4, 3, 2) * 10, np.eye(4))
f.header.extensions.append(nib.nifti1.Nifti1Extension(6, b"hello fuzz"))
nib.save(f, d + "f64_ext.nii")
u = nib.Nifti1Image(a.astype(np.uint16) * 300, np.eye(4))
u.set_sform(None, code=0)
u.set_qform(None, code=0)
nib.save(u, d + "u16_pixdim.nii.gz")
