//! Seeded random streams. Every random draw of the crate comes from a
//! ChaCha8 stream named by what it is for and indexed by the run's seed and
//! counters, so that a draw never depends on thread scheduling, on how many
//! other draws a run makes, or on the order of subjects.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};

/// A stream seeded by SHA-256 of `namespace`, `seed` (little endian),
/// `domain` and each counter (u64, little endian), in that order.
pub fn hashed(namespace: &[u8], seed: u64, domain: &str, counters: &[u64]) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(namespace);
    h.update(seed.to_le_bytes());
    h.update(domain.as_bytes());
    for c in counters {
        h.update(c.to_le_bytes());
    }
    ChaCha8Rng::from_seed(h.finalize().into())
}

/// Training and fitting: the draw `domain` ("batch", "points", "codes",
/// "fit-points", ...) of step `step` and batch slot `slot`.
pub fn step_rng(seed: u64, domain: &str, step: usize, slot: usize) -> ChaCha8Rng {
    hashed(b"chdmesh-train", seed, domain, &[step as u64, slot as u64])
}

/// Generation: the shape code of subject `index` of a run with `seed`,
/// independent of how many subjects run, in which order or on which shard.
pub fn code_rng(seed: u64, index: usize) -> ChaCha8Rng {
    hashed(b"chdmesh-code", seed, "", &[index as u64])
}

/// The phantom cohort: subject `index` of a cohort with `seed` (ChaCha8's
/// own stream selector, so the phantoms of a seed never share a stream).
pub fn phantom_rng(seed: u64, index: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64 + 1);
    rng
}
