//! Fixed-size string storage for the zero-copy messages.
//!
//! Two forms, both plain byte arrays (alignment 1, no heap):
//!
//! - [`NulString<N>`]: UTF-8 padded with NUL bytes; the string ends at the first NUL, or fills
//!   all `N` bytes. Used for short names and texts.
//! - [`ByteBuf<N>`]: the bytes of a string whose length is kept in a sibling `*_len` field of
//!   the message (the JSON documents of the job protocol).
//!
//! Neither may contain a NUL byte inside the string: the CDR form of a string is NUL
//! terminated, so such a string could not cross to DDS or MCAP unchanged.

use std::fmt;

use iceoryx2::prelude::ZeroCopySend;

use crate::error::Problem;

/// Checks `s` fits `limit` bytes and has no NUL.
fn check_str(s: &str, limit: usize) -> Result<(), Problem> {
    if s.len() > limit {
        return Err(Problem::TooLong {
            len: s.len(),
            limit,
        });
    }
    if let Some(at) = s.bytes().position(|b| b == 0) {
        return Err(Problem::Nul(at));
    }
    Ok(())
}

/// The longest prefix of `s` that has at most `limit` bytes, ends on a character boundary and
/// stops before the first NUL.
fn truncated(s: &str, limit: usize) -> &str {
    let s = match s.find('\0') {
        Some(at) => &s[..at],
        None => s,
    };
    if s.len() <= limit {
        return s;
    }
    let mut end = limit;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    &s[..end]
}

/// A UTF-8 string of at most `N` bytes, padded with NUL bytes.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend)]
pub struct NulString<const N: usize>([u8; N]);

impl<const N: usize> NulString<N> {
    /// The capacity, in bytes.
    pub const CAPACITY: usize = N;

    /// The empty string.
    pub const fn empty() -> Self {
        NulString([0; N])
    }

    /// `s` as a padded string; fails if it is longer than `N` bytes or contains NUL.
    pub fn new(s: &str) -> Result<Self, Problem> {
        let mut out = Self::empty();
        out.set(s)?;
        Ok(out)
    }

    /// Replaces the contents with `s`; on error the contents are unchanged.
    pub fn set(&mut self, s: &str) -> Result<(), Problem> {
        check_str(s, N)?;
        self.0 = [0; N];
        self.0[..s.len()].copy_from_slice(s.as_bytes());
        Ok(())
    }

    /// Replaces the contents with the longest prefix of `s` that fits (cut at a character
    /// boundary, and before a NUL if `s` has one). Returns whether `s` was cut.
    pub fn set_truncated(&mut self, s: &str) -> bool {
        let t = truncated(s, N);
        self.0 = [0; N];
        self.0[..t.len()].copy_from_slice(t.as_bytes());
        t.len() != s.len()
    }

    /// Length of the string in bytes: up to the first NUL, or `N`.
    pub fn len(&self) -> usize {
        self.0.iter().position(|&b| b == 0).unwrap_or(N)
    }

    /// Whether the string is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The string; fails if it is not UTF-8 or the padding after it is not all zero.
    pub fn as_str(&self) -> Result<&str, Problem> {
        let len = self.len();
        if let Some(at) = self.0[len..].iter().position(|&b| b != 0) {
            return Err(Problem::DirtyPadding(len + at));
        }
        std::str::from_utf8(&self.0[..len]).map_err(|e| Problem::InvalidUtf8(e.to_string()))
    }

    /// The string with invalid UTF-8 replaced by U+FFFD.
    pub fn to_string_lossy(&self) -> String {
        String::from_utf8_lossy(&self.0[..self.len()]).into_owned()
    }

    /// The raw buffer.
    pub fn as_bytes(&self) -> &[u8; N] {
        &self.0
    }

    /// A string over a raw buffer, unchecked (see [`NulString::as_str`] for the checks).
    pub const fn from_bytes(bytes: [u8; N]) -> Self {
        NulString(bytes)
    }
}

impl<const N: usize> Default for NulString<N> {
    fn default() -> Self {
        Self::empty()
    }
}

impl<const N: usize> fmt::Debug for NulString<N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(&self.to_string_lossy(), f)
    }
}

/// The bytes of a string of at most `N` bytes whose length is stored elsewhere in the message.
/// Bytes past the length are zero when set through [`ByteBuf::set`].
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, Hash, ZeroCopySend)]
pub struct ByteBuf<const N: usize>([u8; N]);

impl<const N: usize> ByteBuf<N> {
    /// The capacity, in bytes.
    pub const CAPACITY: usize = N;

    /// An all-zero buffer.
    pub const fn zeroed() -> Self {
        ByteBuf([0; N])
    }

    /// Stores `s` and returns its length; fails if it is longer than `N` bytes or contains NUL.
    /// On error the contents are unchanged.
    pub fn set(&mut self, s: &str) -> Result<u32, Problem> {
        check_str(s, N)?;
        self.0 = [0; N];
        self.0[..s.len()].copy_from_slice(s.as_bytes());
        Ok(s.len() as u32)
    }

    /// Stores the longest prefix of `s` that fits (see [`NulString::set_truncated`]) and
    /// returns its length.
    pub fn set_truncated(&mut self, s: &str) -> u32 {
        let t = truncated(s, N);
        self.0 = [0; N];
        self.0[..t.len()].copy_from_slice(t.as_bytes());
        t.len() as u32
    }

    /// The first `len` bytes as a string; fails if `len > N`, the bytes are not UTF-8 or they
    /// contain NUL.
    pub fn get(&self, len: u32) -> Result<&str, Problem> {
        let len = len as usize;
        if len > N {
            return Err(Problem::OutOfRange {
                value: len.to_string(),
                allowed: format!("0..={N}"),
            });
        }
        let s =
            std::str::from_utf8(&self.0[..len]).map_err(|e| Problem::InvalidUtf8(e.to_string()))?;
        if let Some(at) = s.bytes().position(|b| b == 0) {
            return Err(Problem::Nul(at));
        }
        Ok(s)
    }

    /// The first `min(len, N)` bytes, with invalid UTF-8 replaced by U+FFFD.
    pub fn to_string_lossy(&self, len: u32) -> String {
        let len = (len as usize).min(N);
        String::from_utf8_lossy(&self.0[..len]).into_owned()
    }

    /// The raw buffer.
    pub fn as_bytes(&self) -> &[u8; N] {
        &self.0
    }

    /// A buffer over raw bytes.
    pub const fn from_bytes(bytes: [u8; N]) -> Self {
        ByteBuf(bytes)
    }
}

impl<const N: usize> Default for ByteBuf<N> {
    fn default() -> Self {
        Self::zeroed()
    }
}

impl<const N: usize> fmt::Debug for ByteBuf<N> {
    /// Shows the bytes up to the last non-zero one, as lossy UTF-8, cut after 80 characters.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let used = self.0.iter().rposition(|&b| b != 0).map_or(0, |p| p + 1);
        let text = String::from_utf8_lossy(&self.0[..used]);
        let mut shown: String = text.chars().take(80).collect();
        if shown.len() < text.len() {
            shown.push('…');
        }
        write!(f, "ByteBuf<{N}>({shown:?})")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nul_string_set_get_and_limits() {
        let mut s = NulString::<4>::empty();
        assert_eq!(s.as_str(), Ok(""));
        s.set("abcd").unwrap();
        assert_eq!(s.as_str(), Ok("abcd"));
        assert_eq!(s.set("abcde"), Err(Problem::TooLong { len: 5, limit: 4 }));
        assert_eq!(s.as_str(), Ok("abcd"));
        s.set("ab").unwrap();
        assert_eq!(s.as_bytes(), b"ab\0\0");
        assert_eq!(s.set("a\0b"), Err(Problem::Nul(1)));
        assert!(matches!(
            NulString::<4>::from_bytes([0xff, 0, 0, 0]).as_str(),
            Err(Problem::InvalidUtf8(_))
        ));
        assert_eq!(
            NulString::<4>::from_bytes([b'a', 0, b'b', 0]).as_str(),
            Err(Problem::DirtyPadding(2))
        );
    }

    #[test]
    fn truncation_respects_char_boundaries() {
        let mut s = NulString::<4>::empty();
        // "aé€" = 1 + 2 + 3 bytes; only "aé" fits in 4.
        assert!(s.set_truncated("aé€"));
        assert_eq!(s.as_str(), Ok("aé"));
        assert!(s.set_truncated("x\0y"));
        assert_eq!(s.as_str(), Ok("x"));
        let mut b = ByteBuf::<5>::zeroed();
        assert_eq!(b.set_truncated("ab€"), 5);
        assert_eq!(b.set_truncated("abc€"), 3);
        assert_eq!(b.get(3), Ok("abc"));
    }

    #[test]
    fn byte_buf_lengths() {
        let mut b = ByteBuf::<8>::zeroed();
        assert_eq!(b.set("{\"a\":1}"), Ok(7));
        assert_eq!(b.get(7), Ok("{\"a\":1}"));
        assert!(matches!(b.get(9), Err(Problem::OutOfRange { .. })));
        assert_eq!(
            b.set("123456789"),
            Err(Problem::TooLong { len: 9, limit: 8 })
        );
        assert_eq!(b.get(8), Err(Problem::Nul(7)));
    }
}
