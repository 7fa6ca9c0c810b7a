//! CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), table-driven, and LevelDB's
//! masking of stored CRCs, as TensorFlow's tensor bundles and their index tables use them.

const POLY: u32 = 0x82F6_3B78;

const TABLE: [u32; 256] = {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ POLY } else { c >> 1 };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
};

/// The CRC-32C of `data`.
pub fn crc32c(data: &[u8]) -> u32 {
    extend(0, data)
}

/// Continues `crc` (a finished CRC-32C of earlier bytes) over `data`.
pub fn extend(crc: u32, data: &[u8]) -> u32 {
    let mut c = !crc;
    for &b in data {
        c = TABLE[((c ^ u32::from(b)) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// LevelDB's `crc32c::Mask`: what tables and bundles store, so that a CRC of bytes that
/// themselves hold CRCs is not degenerate.
pub fn mask(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_vectors() {
        // The standard check value, and RFC 3720 (iSCSI) B.4's 32 zeros, ones and ramp.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xffu8; 32]), 0x62A8_AB43);
        let ramp: Vec<u8> = (0..32).collect();
        assert_eq!(crc32c(&ramp), 0x46DD_794E);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn extend_continues_and_mask_is_leveldbs() {
        assert_eq!(extend(crc32c(b"1234"), b"56789"), crc32c(b"123456789"));
        // LevelDB: Mask(c) = ((c >> 15) | (c << 17)) + 0xa282ead8.
        assert_eq!(mask(0xE306_9283), 0x2507_C60Du32.wrapping_add(0xa282_ead8));
    }
}
