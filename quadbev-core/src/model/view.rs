//! Typed, zero-copy views of little-endian arrays.
//!
//! * [`LeSlice`]: a safe reader that decodes element `i` with `from_le_bytes` on demand; works
//!   on any endianness and any alignment.
//! * [`cast_slice`]: on little-endian targets, the bytes reinterpreted as `&[T]` after checking
//!   alignment and length (`bytemuck`, no `unsafe` here; the decoding path is [`LeSlice`]).
//!   `i8` needs no byte order and is available everywhere ([`as_i8`]).

use core::marker::PhantomData;

use super::format::ElemType;

mod sealed {
    pub trait Sealed {}
}

/// An integer type a section may hold. Sealed: only `i8`, `u8`, `i16`, `u16`, `i32`, `u32`,
/// types with no padding for which every bit pattern is a value (`bytemuck::Pod`).
pub trait LeElem: bytemuck::Pod + sealed::Sealed {
    /// The element type in a section entry.
    const ELEM: ElemType;
    /// Bytes per element.
    const SIZE: usize;
    /// Decodes one element from exactly [`Self::SIZE`] little-endian bytes (`None` otherwise).
    fn from_le(bytes: &[u8]) -> Option<Self>;
    /// Writes the little-endian bytes of `self` into `out[..SIZE]`
    /// (`None` when `out` is shorter).
    fn write_le(self, out: &mut [u8]) -> Option<()>;
}

macro_rules! le_elem {
    ($t:ty, $elem:expr) => {
        impl sealed::Sealed for $t {}
        impl LeElem for $t {
            const ELEM: ElemType = $elem;
            const SIZE: usize = core::mem::size_of::<$t>();
            #[inline]
            fn from_le(bytes: &[u8]) -> Option<Self> {
                Some(<$t>::from_le_bytes(bytes.try_into().ok()?))
            }
            #[inline]
            fn write_le(self, out: &mut [u8]) -> Option<()> {
                out.get_mut(..Self::SIZE)?
                    .copy_from_slice(&self.to_le_bytes());
                Some(())
            }
        }
    };
}

le_elem!(i8, ElemType::I8);
le_elem!(u8, ElemType::U8);
le_elem!(i16, ElemType::I16);
le_elem!(u16, ElemType::U16);
le_elem!(i32, ElemType::I32);
le_elem!(u32, ElemType::U32);

/// A little-endian array of `T` over borrowed bytes.
#[derive(Debug, Clone, Copy)]
pub struct LeSlice<'a, T> {
    bytes: &'a [u8],
    _t: PhantomData<T>,
}

impl<'a, T: LeElem> LeSlice<'a, T> {
    /// A view of `bytes`, `None` unless its length is a multiple of the element size.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        if !bytes.len().is_multiple_of(T::SIZE) {
            return None;
        }
        Some(Self {
            bytes,
            _t: PhantomData,
        })
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / T::SIZE
    }

    /// True when there is no element.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Element `i`, `None` when out of range.
    #[inline]
    pub fn get(&self, i: usize) -> Option<T> {
        let start = i.checked_mul(T::SIZE)?;
        let end = start.checked_add(T::SIZE)?;
        T::from_le(self.bytes.get(start..end)?)
    }

    /// Elements `range.start .. range.end` as a view, `None` when out of range.
    pub fn sub(&self, start: usize, len: usize) -> Option<Self> {
        let a = start.checked_mul(T::SIZE)?;
        let b = start.checked_add(len)?.checked_mul(T::SIZE)?;
        Some(Self {
            bytes: self.bytes.get(a..b)?,
            _t: PhantomData,
        })
    }

    /// Every element in order.
    pub fn iter(&self) -> impl Iterator<Item = T> + 'a {
        self.bytes.chunks_exact(T::SIZE).filter_map(T::from_le)
    }

    /// The underlying bytes.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

/// The bytes as `&[i8]` (same size and alignment as `u8`; valid on every target).
pub fn as_i8(bytes: &[u8]) -> &[i8] {
    // Same size and alignment: bytemuck's size and alignment checks are decided at compile
    // time and cannot fail.
    bytemuck::cast_slice(bytes)
}

/// On little-endian targets: the bytes as `&[T]`, `None` when the start is not aligned to
/// `T` or the length is not a multiple of its size. After a successful
/// [`Blob::parse`](super::Blob::parse) a section's payload always passes both checks for its
/// own element type. The safe equivalent, on any target, is [`LeSlice`].
#[cfg(target_endian = "little")]
pub fn cast_slice<T: LeElem>(bytes: &[u8]) -> Option<&[T]> {
    // `T` is one of the sealed primitive integers (`Pod`: no padding, every bit pattern is a
    // value); on a little-endian target its memory representation is its little-endian
    // encoding. bytemuck checks the start's alignment and that the length is a whole number
    // of elements.
    bytemuck::try_cast_slice(bytes).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn le_slice_reads_little_endian() {
        let b = [0x01, 0x02, 0x03, 0x04, 0xFF, 0xFF, 0xFF, 0x7F];
        let v = LeSlice::<u32>::new(&b).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v.get(0), Some(0x0403_0201));
        assert_eq!(v.get(1), Some(0x7FFF_FFFF));
        assert_eq!(v.get(2), None);
        assert_eq!(v.get(usize::MAX), None);
        let w = LeSlice::<i16>::new(&b).unwrap();
        assert_eq!(
            w.iter().collect::<Vec<_>>(),
            vec![0x0201, 0x0403, -1, 0x7FFF]
        );
        assert_eq!(
            w.sub(1, 2).unwrap().iter().collect::<Vec<_>>(),
            vec![0x0403, -1]
        );
        assert!(w.sub(3, 2).is_none());
        assert!(LeSlice::<u16>::new(&b[..3]).is_none());
        let i = LeSlice::<i8>::new(&b).unwrap();
        assert_eq!(i.get(4), Some(-1));
    }

    #[test]
    fn as_i8_keeps_bits() {
        let b = [0u8, 1, 127, 128, 255];
        assert_eq!(as_i8(&b), &[0i8, 1, 127, -128, -1]);
    }

    #[cfg(target_endian = "little")]
    #[test]
    fn cast_matches_le_slice_and_checks_alignment() {
        #[repr(C, align(16))]
        struct A([u8; 20]);
        let mut a = A([0; 20]);
        for (i, x) in a.0.iter_mut().enumerate() {
            *x = (i * 37 + 5) as u8;
        }
        let s: &[i32] = cast_slice(&a.0[..16]).unwrap();
        let v = LeSlice::<i32>::new(&a.0[..16]).unwrap();
        assert_eq!(s.len(), 4);
        for (k, x) in s.iter().enumerate() {
            assert_eq!(Some(*x), v.get(k));
        }
        assert!(cast_slice::<i32>(&a.0[1..17]).is_none(), "misaligned start");
        assert!(cast_slice::<i32>(&a.0[..15]).is_none(), "ragged length");
        let h: &[u16] = cast_slice(&a.0[2..6]).unwrap();
        assert_eq!(h[0], u16::from_le_bytes([a.0[2], a.0[3]]));
    }
}
