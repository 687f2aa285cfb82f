//! Helpers shared by the hand-written CPU kernels of the fused ops ([`super::gru`],
//! [`super::norm_op`], [`crate::fused`]): contiguous f32 views of candle storage and a bounds-checked matrix product
//! on strided slices (the `gemm` crate candle's own CPU matmul uses).

use candle_core::{CpuStorage, Layout, Result};

/// The f32 elements of a contiguous `storage` as laid out by `layout`.
pub fn contiguous_f32<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        candle_core::bail!("{op} supports f32 only")
    };
    let Some((start, end)) = layout.contiguous_offsets() else {
        candle_core::bail!("{op} needs contiguous inputs")
    };
    Ok(&data[start..end])
}

/// Whether the CPU has AVX2 and FMA: the fused kernels then run a copy of their element loops
/// compiled for them (8 lanes instead of SSE2's 4; the arithmetic, and so every result, is the
/// same: no operation is contracted into an FMA).
pub fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Defines `$name`, which runs the `#[inline(always)]` function `$generic` (same arguments)
/// compiled with AVX2 when [`has_avx2`], else as compiled for the baseline target.
macro_rules! simd_dispatch {
    ($(#[$doc:meta])* fn $name:ident => $generic:ident ($($arg:ident : $ty:ty),* $(,)?)) => {
        $(#[$doc])*
        #[allow(clippy::too_many_arguments)]
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) {
                    $generic($($arg),*)
                }
                if $crate::nn::kernel::has_avx2() {
                    // SAFETY: the CPU has the features `avx2` is compiled for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            $generic($($arg),*)
        }
    };
}
pub(crate) use simd_dispatch;

/// Σ_{i<n} f(i) in eight interleaved partial sums (lane l adds i ≡ l mod 8), which the
/// compiler keeps in one vector register; a plain `sum` is one sequential chain of adds.
#[inline(always)]
pub fn lane_sum(n: usize, f: impl Fn(usize) -> f32) -> f32 {
    let mut acc = [0f32; 8];
    let full = n / 8 * 8;
    for c in (0..full).step_by(8) {
        for (l, a) in acc.iter_mut().enumerate() {
            *a += f(c + l);
        }
    }
    let mut tail = 0f32;
    for i in full..n {
        tail += f(i);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// A strided matrix inside a slice: element (i, j) is `data[offset + i·rs + j·cs]`.
#[derive(Debug, Clone, Copy)]
pub struct Mat {
    /// Index of element (0, 0).
    pub offset: usize,
    /// Rows.
    pub rows: usize,
    /// Columns.
    pub cols: usize,
    /// Row stride (elements).
    pub rs: usize,
    /// Column stride (elements).
    pub cs: usize,
}

impl Mat {
    /// A row-major matrix of `rows` × `cols` with row stride `rs`, starting at `offset`.
    pub fn rows(offset: usize, rows: usize, cols: usize, rs: usize) -> Self {
        Self { offset, rows, cols, rs, cs: 1 }
    }

    /// The transpose (same elements).
    pub fn t(self) -> Self {
        Self { offset: self.offset, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }

    fn check(&self, len: usize, what: &str) -> Result<()> {
        if self.rows == 0 || self.cols == 0 {
            return Ok(());
        }
        let last = self.offset + (self.rows - 1) * self.rs + (self.cols - 1) * self.cs;
        if last >= len {
            candle_core::bail!("{what}: a {}x{} matrix at {} reaches {last}, past {len}. This is a bug.", self.rows, self.cols, self.offset)
        }
        Ok(())
    }
}

/// `dst ← dst + a·b` when `accumulate`, else `dst ← a·b`, with the parallelism candle's own
/// matmul uses (`RAYON_NUM_THREADS`). `dst` must not overlap `a` or `b` (they are distinct
/// slices). Errors if a matrix reaches past its slice or the shapes disagree.
pub fn matmul_into(dst: &mut [f32], d: Mat, a: &[f32], am: Mat, b: &[f32], bm: Mat, accumulate: bool) -> Result<()> {
    let threads = candle_core::utils::get_num_threads();
    let parallelism = if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None };
    matmul(dst, d, a, am, b, bm, accumulate, parallelism)
}

/// [`matmul_into`] on the calling thread only: for callers that already split their work over
/// the rayon pool (the fused inference path parallelises over rows, not inside a product).
pub fn matmul_into_serial(dst: &mut [f32], d: Mat, a: &[f32], am: Mat, b: &[f32], bm: Mat, accumulate: bool) -> Result<()> {
    matmul(dst, d, a, am, b, bm, accumulate, gemm::Parallelism::None)
}

#[allow(clippy::too_many_arguments)]
fn matmul(dst: &mut [f32], d: Mat, a: &[f32], am: Mat, b: &[f32], bm: Mat, accumulate: bool, parallelism: gemm::Parallelism) -> Result<()> {
    if am.rows != d.rows || bm.cols != d.cols || am.cols != bm.rows {
        candle_core::bail!(
            "matmul of {}x{} by {}x{} into {}x{}. This is a bug.",
            am.rows, am.cols, bm.rows, bm.cols, d.rows, d.cols
        )
    }
    d.check(dst.len(), "matmul destination")?;
    am.check(a.len(), "matmul lhs")?;
    bm.check(b.len(), "matmul rhs")?;
    if d.rows == 0 || d.cols == 0 {
        return Ok(());
    }
    if am.cols == 0 {
        if !accumulate {
            for i in 0..d.rows {
                for j in 0..d.cols {
                    dst[d.offset + i * d.rs + j * d.cs] = 0.0;
                }
            }
        }
        return Ok(());
    }
    // SAFETY: every element the product reads or writes lies inside its slice (checked above),
    // `dst` is a unique borrow distinct from `a` and `b`, and all strides fit in isize (they
    // index slices).
    unsafe {
        gemm::gemm(
            d.rows,
            d.cols,
            am.cols,
            dst.as_mut_ptr().add(d.offset),
            d.cs as isize,
            d.rs as isize,
            accumulate,
            a.as_ptr().add(am.offset),
            am.cs as isize,
            am.rs as isize,
            b.as_ptr().add(bm.offset),
            bm.cs as isize,
            bm.rs as isize,
            1.0f32,
            1.0f32,
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}
