//! Splitting one sweep over several machines: `--shard K/N` names the K-th of N
//! contiguous ranges of whole chunks.
//!
//! This file exists so that every machine of a job array, given only the sweep
//! file, K and N, computes the same partition without talking to the others.
//! Chunks, not points, are partitioned: a chunk is the unit of checkpointing
//! (`checkpoint.rs`), and its size does not depend on the backend, so a shard's
//! points, Monte Carlo samples included, are exactly those a single run computes
//! at the same global indices. `ridesweep merge` joins the shards in chunk order.
use std::fmt;
use std::ops::Range;
use std::str::FromStr;

/// Most shards a sweep may be split into.
pub const MAX_SHARDS: u64 = 1_000_000;

/// Shard `k` of `n` (1 ≤ k ≤ n).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Shard {
    pub k: u64,
    pub n: u64,
}

impl Shard {
    /// The whole run as one shard.
    pub const WHOLE: Shard = Shard { k: 1, n: 1 };

    /// The chunks of this shard out of `n_chunks`: shard k holds
    /// `⌊C(k−1)/N⌋ .. ⌊Ck/N⌋`, so the ranges tile `0..C` in order and differ in
    /// length by at most one chunk. With N > C some shards are empty.
    pub fn chunks(&self, n_chunks: u64) -> Range<u64> {
        let at = |k: u64| (u128::from(n_chunks) * u128::from(k) / u128::from(self.n)) as u64;
        at(self.k - 1)..at(self.k)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.k, self.n)
    }
}

impl FromStr for Shard {
    type Err = String;

    /// `K/N`, e.g. `3/8`.
    fn from_str(s: &str) -> Result<Shard, String> {
        let hint = "write K/N with 1 ≤ K ≤ N, e.g. 3/8 (with Slurm: $SLURM_ARRAY_TASK_ID/N)";
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("`{s}` is not K/N: {hint}"))?;
        let num = |x: &str| {
            x.trim()
                .parse::<u64>()
                .map_err(|_| format!("`{s}`: `{x}` is not a whole number: {hint}"))
        };
        let (k, n) = (num(k)?, num(n)?);
        if n == 0 || n > MAX_SHARDS {
            return Err(format!("`{s}`: N must be 1 to {MAX_SHARDS}"));
        }
        if !(1..=n).contains(&k) {
            return Err(format!("`{s}`: K must be 1 to N = {n}: {hint}"));
        }
        Ok(Shard { k, n })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_refuses() {
        assert_eq!("3/8".parse::<Shard>(), Ok(Shard { k: 3, n: 8 }));
        assert_eq!("1/1".parse::<Shard>(), Ok(Shard::WHOLE));
        for bad in [
            "0/4",
            "5/4",
            "1/0",
            "x/4",
            "4",
            "",
            "-1/4",
            "1/2/3",
            "1/2000000",
        ] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(!e.is_empty(), "{bad}");
        }
    }

    #[test]
    fn ranges_tile_the_chunks_in_order() {
        for n_chunks in [0u64, 1, 2, 7, 64, 1000, u64::MAX / 3] {
            for n in [1u64, 2, 3, 4, 9, 100] {
                let mut next = 0;
                for k in 1..=n {
                    let r = Shard { k, n }.chunks(n_chunks);
                    assert_eq!(r.start, next);
                    assert!(r.end >= r.start);
                    assert!(r.end - r.start <= n_chunks / n + 1);
                    next = r.end;
                }
                assert_eq!(next, n_chunks);
            }
        }
    }
}
