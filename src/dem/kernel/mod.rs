//! The kernels of a DEM step: the arithmetic every schedule runs on its share of the grains
//! and pairs, with no knowledge of threads.
//!
//! | file | what |
//! |---|---|
//! | `contact.rs` | the contact law: spring–dashpot normal force, tangential spring with history, Coulomb cap, over batches of pairs |
//! | `scatter.rs` | the contact passes: each pair's force added to the sums of both its grains, in list order |
//! | `kick.rs` | velocity-Verlet kicks and drift of a run of grains, the finish of the sums into forces, the top wall's rigid move |
//!
//! This file picks the vector width the contact and kick loops run at ([`vector_width_name`]).
//! Every width gives the same bits (no contraction; vector sqrt and division round as the
//! scalar ones).

/// Which vector width the CPU gives the contact and kick loops. The law's loop over a batch
/// only pays off in vector registers of 4 or 8 doubles (with 2, the compiler's cost model keeps
/// it scalar), so those loops are compiled three times and the widest the CPU has is run
/// (`faultmargin bench dem` reports which). Neither form fuses
/// a·b + c into one rounding (Rust never contracts floating-point expressions, even where the
/// CPU has FMA), and vector sqrt and division round as the scalar ones, so every form gives the
/// same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Width {
    Scalar,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// The vector width the DEM loops run at on this CPU (`FAULTMARGIN_DEM_WIDTH` may cap it):
/// "avx512", "avx2" or "scalar". Speed depends on it (on a Zen 1 host without AVX-512 the
/// one-thread step was ≈ 3× slower than on the AVX-512 hosts), so the bench reports it.
pub fn vector_width_name() -> &'static str {
    match width() {
        Width::Scalar => "scalar",
        #[cfg(target_arch = "x86_64")]
        Width::Avx2 => "avx2",
        #[cfg(target_arch = "x86_64")]
        Width::Avx512 => "avx512",
    }
}

/// The widest form the CPU runs, or a narrower one named by `FAULTMARGIN_DEM_WIDTH` (`scalar`,
/// `avx2`), which exists to check that every form gives the same bits. Read once.
#[inline]
pub(crate) fn width() -> Width {
    static WIDTH: std::sync::OnceLock<Width> = std::sync::OnceLock::new();
    *WIDTH.get_or_init(|| {
        let cap = std::env::var("FAULTMARGIN_DEM_WIDTH").unwrap_or_default();
        if cap == "scalar" {
            return Width::Scalar;
        }
        #[cfg(target_arch = "x86_64")]
        {
            if cap != "avx2" && std::arch::is_x86_feature_detected!("avx512f") {
                return Width::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Width::Avx2;
            }
        }
        Width::Scalar
    })
}

/// Defines `$name`, which runs `$body` (an `#[inline(always)]` function with the same
/// arguments) compiled for the widest vector unit the CPU has (see [`Width`]).
macro_rules! dispatch_wide {
    ($name:ident, $body:ident, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        pub(crate) fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                fn avx2($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx512f")]
                fn avx512($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                match width() {
                    // SAFETY: the CPU has the feature, detected at run time by `width`.
                    Width::Avx512 => return unsafe { avx512($($arg),*) },
                    // SAFETY: as above.
                    Width::Avx2 => return unsafe { avx2($($arg),*) },
                    Width::Scalar => {}
                }
            }
            $body($($arg),*)
        }
    };
}

pub mod contact;
pub(crate) mod kick;
pub(crate) mod scatter;
