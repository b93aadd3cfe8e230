//! The pipeline: loading, extraction per label, measurement, writing, report.
