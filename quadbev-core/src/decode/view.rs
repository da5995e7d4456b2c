//! Read-only views of head outputs, shared by the float reference path and the INT8 core.
//!
//! A [`HeadView`] borrows a head output without copying it and answers "the value at
//! (channel, row, column) as `f32`". Two element types and two layouts are supported, in any
//! combination:
//!
//! * [`ViewData::F32`]: the host's float tensors (normally [`Layout::Chw`]);
//! * [`ViewData::I8`]: the core's INT8 activations with their per-tensor [`Quant`]
//!   (normally [`Layout::Hwc`], i.e. NHWC with N = 1), dequantized on the fly as
//!   `((q - zero_point) as f32) * scale`. The integer `q - zero_point` is exact in `f32`, so
//!   an `f32` view of the dequantized data holds bit-identical values and the decoders give
//!   bit-identical results on both.
//!
//! Construction is checked: every dimension non-zero, `c * h * w` without overflow and equal
//! to the slice length, `scale` finite and `> 0`, `zero_point` in `[-128, 127]`. A positive
//! scale makes dequantization strictly increasing, which lets decoders compare raw `i8` codes
//! instead of dequantizing (see [`HeadView::at_least`]).
//!
//! [`HeadView::select_channels`] narrows a view to consecutive channels without copying (the
//! detection decoder reads each NMS group's classes this way): a CHW window is a sub-slice of
//! whole planes, an HWC window keeps the full tensor's channel stride between cells. Element
//! `(ch, row, col)` of a window is element `(first + ch, row, col)` of the view it came from,
//! the same bits, so a decoder gives the same result on a window as on a copy of those
//! channels.

use crate::error::{check_len, checked_product, Error, Result};

/// Order of the elements of a head output in memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Layout {
    /// Channel-major: index `(ch * h + row) * w + col` (PyTorch NCHW with N = 1).
    Chw,
    /// Channel-minor: index `(row * w + col) * c + ch` (the core's NHWC with N = 1).
    Hwc,
}

/// Per-tensor affine quantization of an INT8 activation: `real = (q - zero_point) * scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Quant {
    /// Real value of one quantization step; finite and `> 0`.
    pub scale: f32,
    /// Code of the real value 0, in `[-128, 127]`.
    pub zero_point: i32,
}

impl Quant {
    /// Errors unless `scale` is finite and positive and `zero_point` is in `[-128, 127]`.
    pub fn check(&self) -> Result<()> {
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(Error::InvalidParameter(
                "quant scale must be finite and > 0",
            ));
        }
        if !(-128..=127).contains(&self.zero_point) {
            return Err(Error::InvalidParameter(
                "quant zero point outside [-128, 127]",
            ));
        }
        Ok(())
    }

    /// Dequantizes one code: `((q - zero_point) as f32) * scale`.
    #[inline]
    pub fn dequantize(&self, q: i8) -> f32 {
        // |q - zp| <= 255: exact in i32 and in f32.
        (i32::from(q) - self.zero_point) as f32 * self.scale
    }
}

/// The borrowed elements of a head output.
#[derive(Debug, Clone, Copy)]
pub enum ViewData<'a> {
    /// Float values (host reference path).
    F32(&'a [f32]),
    /// INT8 codes with their quantization (core path).
    I8 {
        /// The codes.
        data: &'a [i8],
        /// How to turn a code into a real value.
        quant: Quant,
    },
}

/// A validated read-only view of one head output of `c` channels over an `h x w` BEV grid.
///
/// BEV axis convention of every decoder: row `r` is the y index, column `col` the x index;
/// cell `(r, col)` covers `[x_min + col * cell, x_min + (col + 1) * cell)` in x and likewise
/// in y (see [`super::BevGrid`]).
#[derive(Debug, Clone, Copy)]
pub struct HeadView<'a> {
    data: ViewData<'a>,
    layout: Layout,
    c: usize,
    h: usize,
    w: usize,
    /// Elements from one cell's channel 0 to the next cell's ([`Layout::Hwc`]; `c` unless the
    /// view is a channel window of a wider tensor). Always `c` for [`Layout::Chw`].
    stride: usize,
}

/// A precomputed test `value >= t` for one view (see [`HeadView::at_least`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Cut {
    /// Float view: compare the value (`NaN` never passes).
    F32(f32),
    /// INT8 view: compare the raw code with the smallest passing code (`128` if none passes).
    I8(i16),
}

impl<'a> HeadView<'a> {
    /// A view of `data` as `c` channels of `h x w` in `layout`; checks the dimensions, the
    /// length and (for INT8) the quantization.
    pub fn new(data: ViewData<'a>, layout: Layout, c: usize, h: usize, w: usize) -> Result<Self> {
        if c == 0 {
            return Err(Error::ZeroDimension("head view channels"));
        }
        if h == 0 {
            return Err(Error::ZeroDimension("head view rows"));
        }
        if w == 0 {
            return Err(Error::ZeroDimension("head view columns"));
        }
        let len = checked_product(&[c, h, w], "head view")?;
        let actual = match data {
            ViewData::F32(d) => d.len(),
            ViewData::I8 { data, quant } => {
                quant.check()?;
                data.len()
            }
        };
        check_len("head view data", len, actual)?;
        Ok(Self {
            data,
            layout,
            c,
            h,
            w,
            stride: c,
        })
    }

    /// The view of channels `first..first + count` of this one, without copying (module doc).
    /// Errors when `count` is zero or the channels are not all in the view.
    pub fn select_channels(&self, first: usize, count: usize) -> Result<Self> {
        if count == 0 {
            return Err(Error::ZeroDimension("head view window channels"));
        }
        let end = first
            .checked_add(count)
            .ok_or(Error::SizeOverflow("head view window"))?;
        if end > self.c {
            return Err(Error::InvalidParameter(
                "head view window outside the view's channels",
            ));
        }
        let overflow = Error::SizeOverflow("head view window");
        let cells = self.h.checked_mul(self.w).ok_or(overflow)?;
        let (start, len, stride) = match self.layout {
            // Whole planes: channels first..end are contiguous.
            Layout::Chw => (
                first.checked_mul(cells).ok_or(overflow)?,
                count.checked_mul(cells).ok_or(overflow)?,
                count,
            ),
            // From channel `first` of cell 0 to channel `end - 1` of the last cell.
            Layout::Hwc => (
                first,
                cells
                    .checked_sub(1)
                    .and_then(|v| v.checked_mul(self.stride))
                    .and_then(|v| v.checked_add(count))
                    .ok_or(overflow)?,
                self.stride,
            ),
        };
        let stop = start.checked_add(len).ok_or(overflow)?;
        let short = Error::InvalidParameter("head view window outside the data");
        let data = match self.data {
            ViewData::F32(d) => ViewData::F32(d.get(start..stop).ok_or(short)?),
            ViewData::I8 { data, quant } => ViewData::I8 {
                data: data.get(start..stop).ok_or(short)?,
                quant,
            },
        };
        Ok(Self {
            data,
            layout: self.layout,
            c: count,
            h: self.h,
            w: self.w,
            stride,
        })
    }

    /// A float view in channel-major layout (the host's CHW tensors).
    pub fn f32_chw(data: &'a [f32], c: usize, h: usize, w: usize) -> Result<Self> {
        Self::new(ViewData::F32(data), Layout::Chw, c, h, w)
    }

    /// An INT8 view in channel-minor layout (the core's NHWC tensors, N = 1). The dimensions
    /// are given in the same order as everywhere else: channels, rows, columns.
    pub fn i8_hwc(data: &'a [i8], quant: Quant, c: usize, h: usize, w: usize) -> Result<Self> {
        Self::new(ViewData::I8 { data, quant }, Layout::Hwc, c, h, w)
    }

    /// Number of channels.
    pub fn channels(&self) -> usize {
        self.c
    }

    /// Number of rows (BEV y cells).
    pub fn rows(&self) -> usize {
        self.h
    }

    /// Number of columns (BEV x cells).
    pub fn cols(&self) -> usize {
        self.w
    }

    /// Memory layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// The borrowed elements: `c * h * w` of them, except for an HWC channel window of a wider
    /// tensor ([`HeadView::select_channels`]), whose slice runs from its first channel of cell 0
    /// to its last channel of the last cell with the wider tensor's channels in between.
    pub fn data(&self) -> ViewData<'a> {
        self.data
    }

    /// The codes when this is an INT8 view in [`Layout::Hwc`] whose cells' channels are
    /// contiguous `c`-element chunks (not a window of a wider tensor), which decoders' fast
    /// paths walk directly.
    #[inline]
    pub(crate) fn i8_hwc_codes(&self) -> Option<&'a [i8]> {
        match (self.data, self.layout) {
            (ViewData::I8 { data, .. }, Layout::Hwc) if self.stride == self.c => Some(data),
            _ => None,
        }
    }

    /// The values when this is a float view in [`Layout::Chw`] (each channel a contiguous
    /// `h * w` plane).
    #[inline]
    pub(crate) fn f32_chw_values(&self) -> Option<&'a [f32]> {
        match (self.data, self.layout) {
            (ViewData::F32(data), Layout::Chw) => Some(data),
            _ => None,
        }
    }

    /// Errors unless the view has exactly `c` channels.
    pub fn expect_channels(&self, c: usize, what: &'static str) -> Result<()> {
        if self.c == c {
            Ok(())
        } else {
            Err(Error::ShapeMismatch(what))
        }
    }

    /// Errors unless `other` covers the same `h x w` grid.
    pub fn expect_same_grid(&self, other: &HeadView<'_>, what: &'static str) -> Result<()> {
        if self.h == other.h && self.w == other.w {
            Ok(())
        } else {
            Err(Error::ShapeMismatch(what))
        }
    }

    /// Element index of `(ch, row, col)`; the caller guarantees the coordinates are in range
    /// (then the index is below the data's length, which did not overflow at construction or
    /// windowing; every read goes through `get` anyway).
    #[inline]
    fn index(&self, ch: usize, row: usize, col: usize) -> usize {
        match self.layout {
            Layout::Chw => (ch * self.h + row) * self.w + col,
            Layout::Hwc => (row * self.w + col) * self.stride + ch,
        }
    }

    /// The value at `(ch, row, col)`, or `None` when a coordinate is out of range.
    pub fn get(&self, ch: usize, row: usize, col: usize) -> Option<f32> {
        if ch < self.c && row < self.h && col < self.w {
            Some(self.at(ch, row, col))
        } else {
            None
        }
    }

    /// The value at `(ch, row, col)` for in-range coordinates; `NaN` for out-of-range ones
    /// (decoders only call it inside validated loops, so that branch never produces a value
    /// that matters, and nothing can index out of bounds).
    #[inline]
    pub(crate) fn at(&self, ch: usize, row: usize, col: usize) -> f32 {
        let i = self.index(ch, row, col);
        match self.data {
            ViewData::F32(d) => d.get(i).copied().unwrap_or(f32::NAN),
            ViewData::I8 { data, quant } => match data.get(i) {
                Some(&q) => quant.dequantize(q),
                None => f32::NAN,
            },
        }
    }

    /// The raw INT8 code at `(ch, row, col)` (`None` for float views or out of range).
    #[inline]
    pub(crate) fn code(&self, ch: usize, row: usize, col: usize) -> Option<i8> {
        match self.data {
            ViewData::I8 { data, .. } => data.get(self.index(ch, row, col)).copied(),
            ViewData::F32(_) => None,
        }
    }

    /// Precomputes the test `value >= t` so that INT8 views compare raw codes without
    /// dequantizing. For INT8 the cut is the smallest code `q` whose dequantized value, computed
    /// by exactly the expression [`Quant::dequantize`] uses, is `>= t` (found by scanning the
    /// 256 codes; dequantization is increasing, so every larger code passes too). Hence
    /// [`HeadView::passes`] gives the same answer as `at(..) >= t` on an `f32` view of the
    /// dequantized data, bit for bit. A `NaN` threshold passes nothing.
    pub fn at_least(&self, t: f32) -> Cut {
        match self.data {
            ViewData::F32(_) => Cut::F32(t),
            ViewData::I8 { quant, .. } => {
                let mut first = 128i16;
                for q in (i8::MIN..=i8::MAX).rev() {
                    if quant.dequantize(q) >= t {
                        first = i16::from(q);
                    } else {
                        break;
                    }
                }
                Cut::I8(first)
            }
        }
    }

    /// `value(ch, row, col) >= t` for a cut made by [`HeadView::at_least`] on this view. `NaN`
    /// values never pass. A cut of the other element type, or an out-of-range coordinate,
    /// gives `false`.
    #[inline]
    pub fn passes(&self, cut: Cut, ch: usize, row: usize, col: usize) -> bool {
        if ch >= self.c || row >= self.h || col >= self.w {
            return false;
        }
        match (cut, self.data) {
            (Cut::F32(t), ViewData::F32(_)) => self.at(ch, row, col) >= t,
            (Cut::I8(first), ViewData::I8 { .. }) => match self.code(ch, row, col) {
                Some(q) => i16::from(q) >= first,
                None => false,
            },
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn construction_is_checked() {
        let d = [0.0f32; 12];
        assert!(HeadView::f32_chw(&d, 3, 2, 2).is_ok());
        assert_eq!(
            HeadView::f32_chw(&d, 3, 2, 3).unwrap_err(),
            Error::BufferLength {
                what: "head view data",
                expected: 18,
                actual: 12
            }
        );
        assert!(matches!(
            HeadView::f32_chw(&d, 0, 2, 2),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            HeadView::f32_chw(&d, 3, 0, 2),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            HeadView::f32_chw(&d, 3, 2, 0),
            Err(Error::ZeroDimension(_))
        ));
        assert!(matches!(
            HeadView::f32_chw(&d, usize::MAX, 2, 2),
            Err(Error::SizeOverflow(_))
        ));
        let q = [0i8; 12];
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            let quant = Quant {
                scale: bad,
                zero_point: 0,
            };
            assert!(HeadView::i8_hwc(&q, quant, 3, 2, 2).is_err());
        }
        let quant = Quant {
            scale: 0.1,
            zero_point: 128,
        };
        assert!(HeadView::i8_hwc(&q, quant, 3, 2, 2).is_err());
    }

    #[test]
    fn layouts_index_as_documented() {
        // CHW: value = 100 ch + 10 row + col.
        let (c, h, w) = (3, 2, 4);
        let mut chw = [0.0f32; 24];
        let mut hwc = [0i8; 24];
        for ch in 0..c {
            for r in 0..h {
                for x in 0..w {
                    chw[(ch * h + r) * w + x] = (100 * ch + 10 * r + x) as f32;
                    hwc[(r * w + x) * c + ch] = (40 * ch + 10 * r + x) as i8;
                }
            }
        }
        let a = HeadView::f32_chw(&chw, c, h, w).unwrap();
        let quant = Quant {
            scale: 0.5,
            zero_point: -3,
        };
        let b = HeadView::i8_hwc(&hwc, quant, c, h, w).unwrap();
        for ch in 0..c {
            for r in 0..h {
                for x in 0..w {
                    assert_eq!(a.get(ch, r, x), Some((100 * ch + 10 * r + x) as f32));
                    let q = (40 * ch + 10 * r + x) as f32;
                    assert_eq!(b.get(ch, r, x), Some((q + 3.0) * 0.5));
                }
            }
        }
        assert_eq!(a.get(3, 0, 0), None);
        assert_eq!(a.get(0, 2, 0), None);
        assert_eq!(b.get(0, 0, 4), None);
    }

    /// A channel window reads the same bits as the wider view at `first + ch`, in both
    /// layouts and element types; the HWC window keeps the stride (no fast path), the CHW one
    /// is whole planes; windows of windows compose; bad windows are errors.
    #[test]
    fn channel_windows_read_the_wider_view() {
        let (c, h, w) = (5, 3, 4);
        let chw: [f32; 60] = core::array::from_fn(|i| i as f32 * 0.5 - 7.0);
        let hwc: [i8; 60] = core::array::from_fn(|i| (i as i32 * 3 - 90) as i8);
        let quant = Quant {
            scale: 0.25,
            zero_point: 3,
        };
        let hwc_f: [f32; 60] = core::array::from_fn(|i| i as f32 - 20.0);
        let views = [
            HeadView::f32_chw(&chw, c, h, w).unwrap(),
            HeadView::i8_hwc(&hwc, quant, c, h, w).unwrap(),
            HeadView::new(ViewData::F32(&hwc_f), Layout::Hwc, c, h, w).unwrap(),
        ];
        for v in &views {
            for first in 0..c {
                for n in 1..=c - first {
                    let win = v.select_channels(first, n).unwrap();
                    assert_eq!((win.channels(), win.rows(), win.cols()), (n, h, w));
                    for ch in 0..n {
                        for r in 0..h {
                            for x in 0..w {
                                let (a, b) = (win.get(ch, r, x), v.get(first + ch, r, x));
                                assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
                                assert_eq!(win.code(ch, r, x), v.code(first + ch, r, x));
                            }
                        }
                    }
                    assert_eq!(win.get(n, 0, 0), None);
                    if n >= 2 {
                        let inner = win.select_channels(1, n - 1).unwrap();
                        assert_eq!(
                            inner.get(0, h - 1, w - 1).map(f32::to_bits),
                            v.get(first + 1, h - 1, w - 1).map(f32::to_bits)
                        );
                    }
                }
            }
            assert!(matches!(
                v.select_channels(2, 0),
                Err(Error::ZeroDimension(_))
            ));
            assert!(v.select_channels(3, 3).is_err());
            assert!(v.select_channels(usize::MAX, 2).is_err());
        }
        // The HWC window of a wider tensor has no contiguous fast path; the full one has.
        assert!(views[1].i8_hwc_codes().is_some());
        assert!(views[1]
            .select_channels(1, 2)
            .unwrap()
            .i8_hwc_codes()
            .is_none());
        assert!(views[1]
            .select_channels(0, c)
            .unwrap()
            .i8_hwc_codes()
            .is_some());
        let w0 = views[0].select_channels(2, 2).unwrap();
        assert_eq!(w0.f32_chw_values(), Some(&chw[24..48]));
    }

    #[test]
    fn integer_cut_matches_float_comparison() {
        let codes: [i8; 256] = core::array::from_fn(|i| (i as i32 - 128) as i8);
        for (scale, zp) in [(0.1f32, 0), (0.037, -17), (1.3, 100), (0.0071, -128)] {
            let quant = Quant {
                scale,
                zero_point: zp,
            };
            let deq: [f32; 256] = core::array::from_fn(|i| quant.dequantize(codes[i]));
            let vi = HeadView::i8_hwc(&codes, quant, 1, 16, 16).unwrap();
            let vf = HeadView::f32_chw(&deq, 1, 16, 16).unwrap();
            for t in [-0.7f32, 0.0, -0.0, 0.05, -1e9, 1e9, 0.3] {
                let (ci, cf) = (vi.at_least(t), vf.at_least(t));
                for r in 0..16 {
                    for x in 0..16 {
                        assert_eq!(vi.passes(ci, 0, r, x), vf.passes(cf, 0, r, x));
                        assert_eq!(vf.passes(cf, 0, r, x), vf.at(0, r, x) >= t);
                    }
                }
            }
            // Logit >= 0 is exactly q >= zero point.
            assert_eq!(vi.at_least(0.0), Cut::I8(zp as i16));
            assert_eq!(vi.at_least(f32::NAN), Cut::I8(128));
        }
    }
}
