#!/usr/bin/env bash
# Builds the fuzz seed corpora in fuzz/corpus/{nifti_load,dicom_load} (git-ignored):
# the tiny phantom (seeds/tiny.toml) as .nii, .nii.gz, scalar .nii and DICOM (CT slice +
# SEG) through `medsurf phantom`; generated enhanced multi-frame / SEG / NIfTI files from
# the ignored test `fuzz_regressions::write_seed_corpus`; damaged variants
# (seeds/malformed.py); with the venv's Python (MEDSURF_PYTHON or .venv): NIfTI-2 / big-endian /
# extension layouts from nibabel (seeds/nibabel_seeds.py) and pydicom's small test files.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
mkdir -p "$out/nifti" "$out/dicom"
cargo build --quiet --bin medsurf
bin="${CARGO_TARGET_DIR:-target}/debug/medsurf"
"$bin" phantom fuzz/seeds/tiny.toml -o "$out/nifti/tiny.nii" >/dev/null
"$bin" phantom fuzz/seeds/tiny.toml -o "$out/nifti/tiny.nii.gz" >/dev/null
"$bin" phantom fuzz/seeds/tiny.toml -o "$out/nifti/tiny_scalar.nii" --intensity 1 >/dev/null
"$bin" phantom fuzz/seeds/tiny.toml -o "$out/dcm" --format dicom >/dev/null
cp "$out/dcm/series/IM00001.dcm" "$out/dicom/tiny_ct.dcm"
cp "$out/dcm/seg.dcm" "$out/dicom/tiny_seg.dcm"
MEDSURF_FUZZ_SEEDS="$out" cargo test --quiet --test fuzz_regressions -- --ignored write_seed_corpus >/dev/null
python3 fuzz/seeds/malformed.py "$out"
py="${MEDSURF_PYTHON:-.venv/bin/python}"
if [ -x "$py" ] && pd=$("$py" -c 'import pydicom.data, os; print(os.path.dirname(pydicom.data.__file__))' 2>/dev/null); then
    "$py" fuzz/seeds/nibabel_seeds.py "$out"
    find "$pd/test_files" -maxdepth 1 -name '*.dcm' -size -40k -exec cp {} "$out/dicom/" \;
fi
mkdir -p fuzz/corpus/nifti_load fuzz/corpus/dicom_load
cp "$out"/nifti/* fuzz/corpus/nifti_load/
cp "$out"/dicom/* fuzz/corpus/dicom_load/
echo "seeds: $(ls "$out/nifti" | wc -l) NIfTI, $(ls "$out/dicom" | wc -l) DICOM"
