//! A small, strict zip reader: the central directory (ZIP64 included, as PyTorch's writer
//! emits it), stored or deflated entries, every entry's CRC-32 checked on reading.
//! Multi-disk archives, encryption and other compression methods are refused.

use std::io::Read;

/// One file of the archive, from its central-directory record.
#[derive(Clone, Debug)]
pub struct ZipEntry {
    pub name: String,
    /// 0 stored, 8 deflate.
    pub method: u16,
    pub crc32: u32,
    pub compressed_size: u64,
    pub size: u64,
    /// Offset of the entry's local header.
    pub header_offset: u64,
}

/// What went wrong, and the entry it concerns (`None`: the archive's directory).
#[derive(Debug)]
pub struct ZipError {
    pub entry: Option<String>,
    pub kind: ZipErrorKind,
}

#[derive(Debug)]
pub enum ZipErrorKind {
    Truncated(String),
    Checksum(String),
    Unsupported(String),
    Format(String),
}

fn err(entry: Option<&str>, kind: ZipErrorKind) -> ZipError {
    ZipError {
        entry: entry.map(str::to_string),
        kind,
    }
}

const EOCD_SIG: u32 = 0x0605_4b50;
const ZIP64_EOCD_SIG: u32 = 0x0606_4b50;
const ZIP64_LOCATOR_SIG: u32 = 0x0706_4b50;
const CENTRAL_SIG: u32 = 0x0201_4b50;
const LOCAL_SIG: u32 = 0x0403_4b50;

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_le_bytes(b.get(at..at + 2)?.try_into().ok()?))
}
fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}
fn u64_at(b: &[u8], at: usize) -> Option<u64> {
    Some(u64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?))
}

/// An archive held in memory.
#[derive(Debug)]
pub struct ZipArchive<'a> {
    bytes: &'a [u8],
    entries: Vec<ZipEntry>,
}

impl<'a> ZipArchive<'a> {
    /// Reads the central directory of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Result<Self, ZipError> {
        let dir = |kind| err(None, kind);
        if bytes.len() < 4 || u32_at(bytes, 0) != Some(LOCAL_SIG) {
            return Err(dir(ZipErrorKind::Format(
                "not a zip archive (no local file header at byte 0)".into(),
            )));
        }
        // The end-of-central-directory record: 22 bytes plus a comment of up to 64 KiB.
        let lowest = bytes.len().saturating_sub(22 + 0xffff);
        let eocd = (lowest..=bytes.len().saturating_sub(22))
            .rev()
            .find(|&i| {
                u32_at(bytes, i) == Some(EOCD_SIG)
                    && u16_at(bytes, i + 20).map(|c| i + 22 + c as usize) == Some(bytes.len())
            })
            .ok_or_else(|| {
                dir(ZipErrorKind::Truncated(
                    "no end-of-central-directory record at the end of the file (it is cut short, or not a zip)".into(),
                ))
            })?;
        let disk = u16_at(bytes, eocd + 4).unwrap();
        let cd_disk = u16_at(bytes, eocd + 6).unwrap();
        let mut count = u64::from(u16_at(bytes, eocd + 10).unwrap());
        let mut cd_size = u64::from(u32_at(bytes, eocd + 12).unwrap());
        let mut cd_offset = u64::from(u32_at(bytes, eocd + 16).unwrap());
        if disk != 0 || cd_disk != 0 {
            return Err(dir(ZipErrorKind::Unsupported(
                "a multi-disk (split) archive".into(),
            )));
        }
        if count == 0xffff || cd_size == 0xffff_ffff || cd_offset == 0xffff_ffff {
            // ZIP64: the locator sits right before the classic record.
            let loc = eocd
                .checked_sub(20)
                .filter(|&l| u32_at(bytes, l) == Some(ZIP64_LOCATOR_SIG));
            let loc = loc.ok_or_else(|| {
                dir(ZipErrorKind::Format(
                    "the end record defers to ZIP64, but there is no ZIP64 locator".into(),
                ))
            })?;
            let rec = u64_at(bytes, loc + 8).unwrap();
            let rec = usize::try_from(rec)
                .ok()
                .filter(|&r| u32_at(bytes, r) == Some(ZIP64_EOCD_SIG) && r + 56 <= loc)
                .ok_or_else(|| {
                    dir(ZipErrorKind::Format(format!(
                        "no ZIP64 end record at byte {rec}, where the locator points"
                    )))
                })?;
            count = u64_at(bytes, rec + 32).unwrap();
            cd_size = u64_at(bytes, rec + 40).unwrap();
            cd_offset = u64_at(bytes, rec + 48).unwrap();
        }
        let cd_end = cd_offset.saturating_add(cd_size);
        if cd_end > eocd as u64 {
            return Err(dir(ZipErrorKind::Truncated(format!(
                "the central directory (bytes {cd_offset}..{cd_end}) runs past its end record at byte {eocd}"
            ))));
        }
        let mut entries = Vec::new();
        let mut at = cd_offset as usize;
        for i in 0..count {
            let truncated = || {
                dir(ZipErrorKind::Truncated(format!(
                    "central-directory record {i} of {count} at byte {at} runs past the directory"
                )))
            };
            if u32_at(bytes, at) != Some(CENTRAL_SIG) {
                return Err(dir(ZipErrorKind::Format(format!(
                    "central-directory record {i} of {count}: no signature at byte {at}"
                ))));
            }
            let fixed = bytes.get(at..at + 46).ok_or_else(truncated)?;
            let flags = u16_at(fixed, 8).unwrap();
            let method = u16_at(fixed, 10).unwrap();
            let crc32 = u32_at(fixed, 16).unwrap();
            let mut compressed_size = u64::from(u32_at(fixed, 20).unwrap());
            let mut size = u64::from(u32_at(fixed, 24).unwrap());
            let name_len = u16_at(fixed, 28).unwrap() as usize;
            let extra_len = u16_at(fixed, 30).unwrap() as usize;
            let comment_len = u16_at(fixed, 32).unwrap() as usize;
            let mut header_offset = u64::from(u32_at(fixed, 42).unwrap());
            let end = at + 46 + name_len + extra_len + comment_len;
            if end as u64 > cd_end {
                return Err(truncated());
            }
            let name = std::str::from_utf8(&bytes[at + 46..at + 46 + name_len])
                .map_err(|_| {
                    dir(ZipErrorKind::Format(format!(
                        "central-directory record {i}: the file name is not UTF-8"
                    )))
                })?
                .to_string();
            let entry = Some(name.as_str());
            if flags & 1 != 0 {
                return Err(err(
                    entry,
                    ZipErrorKind::Unsupported("an encrypted entry".into()),
                ));
            }
            if method != 0 && method != 8 {
                return Err(err(
                    entry,
                    ZipErrorKind::Unsupported(format!(
                        "compression method {method} (only stored and deflate are read)"
                    )),
                ));
            }
            // ZIP64 extended information: the saturated fields, in this order.
            let extra = &bytes[at + 46 + name_len..at + 46 + name_len + extra_len];
            let mut e = 0;
            while e + 4 <= extra.len() {
                let id = u16_at(extra, e).unwrap();
                let len = u16_at(extra, e + 2).unwrap() as usize;
                let body = extra.get(e + 4..e + 4 + len).ok_or_else(|| {
                    err(
                        entry,
                        ZipErrorKind::Format("an extra field runs past its record".into()),
                    )
                })?;
                if id == 1 {
                    let mut k = 0;
                    let mut next = |field: &mut u64| -> Result<(), ZipError> {
                        if *field == 0xffff_ffff {
                            *field = u64_at(body, k).ok_or_else(|| {
                                err(
                                    entry,
                                    ZipErrorKind::Format("a short ZIP64 extra field".into()),
                                )
                            })?;
                            k += 8;
                        }
                        Ok(())
                    };
                    next(&mut size)?;
                    next(&mut compressed_size)?;
                    next(&mut header_offset)?;
                }
                e += 4 + len;
            }
            if method == 0 && compressed_size != size {
                return Err(err(
                    entry,
                    ZipErrorKind::Format(format!(
                        "a stored entry of {size} bytes takes {compressed_size} bytes"
                    )),
                ));
            }
            entries.push(ZipEntry {
                name,
                method,
                crc32,
                compressed_size,
                size,
                header_offset,
            });
            at = end;
        }
        Ok(Self { bytes, entries })
    }

    /// The entries in directory order.
    pub fn entries(&self) -> &[ZipEntry] {
        &self.entries
    }

    /// The entry named `name`.
    pub fn find(&self, name: &str) -> Option<&ZipEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The contents of `entry`, decompressed and checked against its CRC-32 and size.
    pub fn read(&self, entry: &ZipEntry) -> Result<Vec<u8>, ZipError> {
        let name = Some(entry.name.as_str());
        let at = usize::try_from(entry.header_offset).unwrap_or(usize::MAX);
        let truncated = |what: String| err(name, ZipErrorKind::Truncated(what));
        let local = self.bytes.get(at..at.saturating_add(30)).ok_or_else(|| {
            truncated(format!(
                "the local header at byte {at} is past the end of the file"
            ))
        })?;
        if u32_at(local, 0) != Some(LOCAL_SIG) {
            return Err(err(
                name,
                ZipErrorKind::Format(format!("no local file header at byte {at}")),
            ));
        }
        let name_len = u16_at(local, 26).unwrap() as usize;
        let extra_len = u16_at(local, 28).unwrap() as usize;
        let local_name = self.bytes.get(at + 30..at + 30 + name_len);
        if local_name != Some(entry.name.as_bytes()) {
            return Err(err(
                name,
                ZipErrorKind::Format(format!(
                    "the local header at byte {at} names another file than the directory"
                )),
            ));
        }
        let start = at + 30 + name_len + extra_len;
        let end = usize::try_from(entry.compressed_size)
            .ok()
            .and_then(|n| start.checked_add(n))
            .filter(|&e| e <= self.bytes.len())
            .ok_or_else(|| {
                truncated(format!(
                    "its {} bytes from byte {start} run past the end of the file ({} bytes)",
                    entry.compressed_size,
                    self.bytes.len()
                ))
            })?;
        let raw = &self.bytes[start..end];
        let data = if entry.method == 0 {
            raw.to_vec()
        } else {
            let mut out = Vec::with_capacity(entry.size.min(1 << 30) as usize);
            flate2::read::DeflateDecoder::new(raw)
                .read_to_end(&mut out)
                .map_err(|e| err(name, ZipErrorKind::Format(format!("deflate stream: {e}"))))?;
            out
        };
        if data.len() as u64 != entry.size {
            return Err(err(
                name,
                ZipErrorKind::Format(format!(
                    "holds {} bytes, the directory says {}",
                    data.len(),
                    entry.size
                )),
            ));
        }
        let crc = crc32fast::hash(&data);
        if crc != entry.crc32 {
            return Err(err(
                name,
                ZipErrorKind::Checksum(format!(
                    "CRC-32 of the contents is {crc:#010x}, the directory says {:#010x} (the file is corrupt)",
                    entry.crc32
                )),
            ));
        }
        Ok(data)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A zip of stored entries as Python's `zipfile` writes them (no data descriptors).
    pub(crate) fn build_zip(files: &[(&str, &[u8])]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut central = Vec::new();
        for (name, data) in files {
            let offset = out.len() as u32;
            let crc = crc32fast::hash(data);
            let header = |sig: u32, central_record: bool| {
                let mut h = Vec::new();
                h.extend_from_slice(&sig.to_le_bytes());
                if central_record {
                    h.extend_from_slice(&20u16.to_le_bytes()); // made by
                }
                h.extend_from_slice(&20u16.to_le_bytes()); // needed
                h.extend_from_slice(&0u16.to_le_bytes()); // flags
                h.extend_from_slice(&0u16.to_le_bytes()); // stored
                h.extend_from_slice(&[0; 4]); // time, date
                h.extend_from_slice(&crc.to_le_bytes());
                h.extend_from_slice(&(data.len() as u32).to_le_bytes());
                h.extend_from_slice(&(data.len() as u32).to_le_bytes());
                h.extend_from_slice(&(name.len() as u16).to_le_bytes());
                h.extend_from_slice(&0u16.to_le_bytes()); // extra
                if central_record {
                    h.extend_from_slice(&[0; 6]); // comment, disk, internal attrs
                    h.extend_from_slice(&[0; 4]); // external attrs
                    h.extend_from_slice(&offset.to_le_bytes());
                }
                h.extend_from_slice(name.as_bytes());
                h
            };
            out.extend(header(LOCAL_SIG, false));
            out.extend_from_slice(data);
            central.extend(header(CENTRAL_SIG, true));
        }
        let cd_offset = out.len() as u32;
        out.extend_from_slice(&central);
        out.extend_from_slice(&EOCD_SIG.to_le_bytes());
        out.extend_from_slice(&[0; 4]);
        out.extend_from_slice(&(files.len() as u16).to_le_bytes());
        out.extend_from_slice(&(files.len() as u16).to_le_bytes());
        out.extend_from_slice(&(central.len() as u32).to_le_bytes());
        out.extend_from_slice(&cd_offset.to_le_bytes());
        out.extend_from_slice(&0u16.to_le_bytes());
        out
    }

    #[test]
    fn reads_stored_entries_and_checks_their_crc() {
        let zip = build_zip(&[("a/x", b"hello"), ("a/y", b"")]);
        let z = ZipArchive::new(&zip).unwrap();
        let names: Vec<_> = z.entries().iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["a/x", "a/y"]);
        assert_eq!(z.read(z.find("a/x").unwrap()).unwrap(), b"hello");
        assert_eq!(z.read(z.find("a/y").unwrap()).unwrap(), b"");

        let mut bad = zip.clone();
        let at = bad.windows(5).position(|w| w == b"hello").unwrap();
        bad[at] = b'j';
        let z = ZipArchive::new(&bad).unwrap();
        let e = z.read(z.find("a/x").unwrap()).unwrap_err();
        assert_eq!(e.entry.as_deref(), Some("a/x"));
        assert!(matches!(e.kind, ZipErrorKind::Checksum(_)), "{e:?}");
    }

    #[test]
    fn a_cut_archive_has_no_directory() {
        let zip = build_zip(&[("a/x", b"hello")]);
        let e = ZipArchive::new(&zip[..zip.len() - 3]).unwrap_err();
        assert!(matches!(e.kind, ZipErrorKind::Truncated(_)), "{e:?}");
        let e = ZipArchive::new(b"not a zip").unwrap_err();
        assert!(matches!(e.kind, ZipErrorKind::Format(_)), "{e:?}");
    }
}
