//! Views of row-major `[rows, cols]` f32 matrices that live inside a larger GPU buffer,
//! so layers can read and write channel slices of a concatenated feature buffer
//! (e.g. `h0 = concat(conv0_obstacle, conv0_fluid, dense0)`, 96 wide).

use lf_gpu::GpuBuf;

/// Element `(r, c)` is `buf[r * stride + offset + c]`.
#[derive(Clone, Copy)]
pub struct MatView<'a> {
    pub buf: &'a GpuBuf<f32>,
    pub stride: u32,
    pub offset: u32,
}

impl<'a> MatView<'a> {
    /// A contiguous `[rows, cols]` matrix occupying the whole buffer.
    pub fn full(buf: &'a GpuBuf<f32>, cols: usize) -> Self {
        Self {
            buf,
            stride: cols as u32,
            offset: 0,
        }
    }
    /// Columns `offset..` of a buffer whose rows are `stride` wide.
    pub fn slice(buf: &'a GpuBuf<f32>, stride: usize, offset: usize) -> Self {
        Self {
            buf,
            stride: stride as u32,
            offset: offset as u32,
        }
    }
}

/// The written counterpart of [`MatView`], same addressing.
pub type MatViewMut<'a> = MatView<'a>;
