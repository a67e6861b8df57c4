//! Training samples (being written).
