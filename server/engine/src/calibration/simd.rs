//! Which SIMD instruction set the hot paths run: pulp's run-time choice
//! (AVX-512, AVX2 or none) under a process-wide cap, so that a bench can
//! measure the AVX2 path on an AVX-512 machine. The batch kernels
//! (`batch`) and the differential evolution's trial building (`de`) both
//! dispatch through one function, `arch`; every path gives the same bits.

use std::sync::atomic::{AtomicU8, Ordering};

use pulp::Arch;

/// The widest instruction set the batch kernels and the optimiser may use: a
/// process-wide cap ([`limit_simd`]) for measuring a narrower path on a wider
/// CPU (the AVX2 path's speed on an AVX-512 machine). Results never depend on
/// it: every path gives the same bits (tested).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum SimdLimit {
    /// Whatever the CPU has (the default).
    Widest = 0,
    /// AVX2 at most.
    Avx2 = 1,
    /// No SIMD: pulp's scalar path.
    Scalar = 2,
}

static SIMD_LIMIT: AtomicU8 = AtomicU8::new(SimdLimit::Widest as u8);

/// Caps the instruction set of every batch made from now on, of the lane-wise
/// sines and of the differential evolution's trial building at `limit`, for
/// the whole process.
pub fn limit_simd(limit: SimdLimit) {
    SIMD_LIMIT.store(limit as u8, Ordering::Relaxed);
}

/// The dispatcher the kernels and the optimiser use: pulp's run-time choice,
/// under the cap.
pub(crate) fn arch() -> Arch {
    match SIMD_LIMIT.load(Ordering::Relaxed) {
        1 => {
            #[cfg(target_arch = "x86_64")]
            if let Some(s) = pulp::x86::V3::try_new() {
                return Arch::V3(s);
            }
            Arch::Scalar
        }
        2 => Arch::Scalar,
        _ => Arch::new(),
    }
}

/// The instruction set the kernels and the optimiser dispatch to: `V4`
/// (AVX-512), `V3` (AVX2 and FMA, though FMA is never used) or `Scalar`
/// (pulp's detection on this CPU, under [`limit_simd`]'s cap).
pub fn simd_name() -> String {
    let name = format!("{:?}", arch());
    name.split('(').next().unwrap_or_default().to_owned()
}

/// Held by the tests that move the process-wide cap, so that one does not
/// move it under another's assertions.
#[cfg(test)]
pub(crate) static CAP_MOVED: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(test)]
mod tests {
    use super::*;

    /// The cap narrows what the kernels dispatch to, and lifting it restores
    /// pulp's own choice. (Other tests may build batches or run DE meanwhile:
    /// every path gives the same bits, so a capped one changes no result.)
    #[test]
    fn the_simd_cap_narrows_the_dispatch() {
        let _cap = CAP_MOVED.lock().unwrap_or_else(|e| e.into_inner());
        let widest = simd_name();
        limit_simd(SimdLimit::Scalar);
        assert_eq!(simd_name(), "Scalar");
        limit_simd(SimdLimit::Avx2);
        let capped = simd_name();
        limit_simd(SimdLimit::Widest);
        assert_eq!(simd_name(), widest);
        match widest.as_str() {
            "V4" | "V3" => assert_eq!(capped, "V3"),
            _ => assert_eq!(capped, "Scalar"),
        }
    }
}
