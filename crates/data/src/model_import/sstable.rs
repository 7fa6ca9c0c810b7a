//! LevelDB's sorted string table, as TensorFlow writes its tensor-bundle index
//! (`tensorflow/core/lib/io/table_builder.cc`): data blocks of prefix-compressed entries
//! with restart points, each block followed by a compression byte and the masked CRC-32C
//! of block and byte; an index block of last-key → block handle; a metaindex block; and a
//! 48-byte footer of the two handles (varints) padded to 40 bytes and the magic number.
//! Every block's CRC is checked; compressed blocks are refused (TensorFlow's bundle
//! writer never compresses).

use super::crc32c;

/// `kTableMagicNumber`, little-endian in the footer's last 8 bytes.
pub const TABLE_MAGIC: u64 = 0xdb47_7524_8b80_fb57;
const FOOTER_LEN: usize = 48;
const TRAILER_LEN: usize = 5;

/// One (key, value) of a table.
pub type Entry = (Vec<u8>, Vec<u8>);

/// What is wrong, and where.
#[derive(Debug, Clone, PartialEq)]
pub struct TableError {
    /// `footer`, `index block`, `data block at byte N`, ...
    pub place: String,
    pub kind: TableErrorKind,
}

#[derive(Debug, Clone, PartialEq)]
pub enum TableErrorKind {
    Truncated(String),
    Checksum(String),
    Unsupported(String),
    Format(String),
}

fn fail<T>(place: &str, kind: TableErrorKind) -> Result<T, TableError> {
    Err(TableError {
        place: place.to_string(),
        kind,
    })
}

/// A block's place in the file.
#[derive(Clone, Copy, Debug, PartialEq)]
struct BlockHandle {
    offset: u64,
    size: u64,
}

/// A varint32/64 of `b` at `*pos`.
fn varint(b: &[u8], pos: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for i in 0..10 {
        let x = *b.get(*pos)?;
        *pos += 1;
        v |= u64::from(x & 0x7f) << (7 * i);
        if x & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

fn handle(b: &[u8], pos: &mut usize) -> Option<BlockHandle> {
    Some(BlockHandle {
        offset: varint(b, pos)?,
        size: varint(b, pos)?,
    })
}

/// The contents of the block at `h` (without its trailer), CRC checked.
fn block<'a>(file: &'a [u8], h: BlockHandle, place: &str) -> Result<&'a [u8], TableError> {
    let body_end = file.len() - FOOTER_LEN;
    let end = h
        .offset
        .checked_add(h.size)
        .and_then(|e| e.checked_add(TRAILER_LEN as u64))
        .filter(|&e| e <= body_end as u64);
    let Some(end) = end else {
        return fail(
            place,
            TableErrorKind::Truncated(format!(
                "its {} bytes at byte {} (and 5-byte trailer) run past the table's blocks, which end at byte {body_end}",
                h.size, h.offset
            )),
        );
    };
    let (start, end) = (h.offset as usize, end as usize);
    let contents = &file[start..end - TRAILER_LEN];
    let kind = file[end - TRAILER_LEN];
    let stored = u32::from_le_bytes(file[end - 4..end].try_into().unwrap());
    let crc = crc32c::mask(crc32c::extend(crc32c::crc32c(contents), &[kind]));
    if crc != stored {
        return fail(
            place,
            TableErrorKind::Checksum(format!(
                "masked CRC-32C of the block is {crc:#010x}, its trailer says {stored:#010x} (the file is corrupt)"
            )),
        );
    }
    match kind {
        0 => Ok(contents),
        1 => fail(
            place,
            TableErrorKind::Unsupported("a snappy-compressed block".into()),
        ),
        k => fail(
            place,
            TableErrorKind::Format(format!("compression type {k}")),
        ),
    }
}

/// Every (key, value) of one block, in order, checking prefix compression and restarts.
fn entries(b: &[u8], place: &str) -> Result<Vec<Entry>, TableError> {
    let bad = |m: String| fail(place, TableErrorKind::Format(m));
    if b.len() < 4 {
        return bad(format!("a block of {} bytes has no restart count", b.len()));
    }
    let n_restarts = u32::from_le_bytes(b[b.len() - 4..].try_into().unwrap()) as usize;
    let Some(data_end) = n_restarts
        .checked_mul(4)
        .and_then(|r| b.len().checked_sub(4 + r))
    else {
        return bad(format!(
            "{n_restarts} restart points do not fit its {} bytes",
            b.len()
        ));
    };
    let restarts: Vec<usize> = b[data_end..b.len() - 4]
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()) as usize)
        .collect();
    let mut out: Vec<Entry> = Vec::new();
    let mut key: Vec<u8> = Vec::new();
    let mut pos = 0;
    let mut starts = Vec::new();
    while pos < data_end {
        let at = pos;
        let head = (|| {
            let shared = varint(b, &mut pos)? as usize;
            let unshared = varint(b, &mut pos)? as usize;
            let value_len = varint(b, &mut pos)? as usize;
            Some((shared, unshared, value_len))
        })();
        let Some((shared, unshared, value_len)) = head else {
            return bad(format!("entry at byte {at}: a varint runs past its data"));
        };
        if shared > key.len() {
            return bad(format!(
                "entry at byte {at} shares {shared} bytes of a {}-byte previous key",
                key.len()
            ));
        }
        let Some(end) = pos
            .checked_add(unshared)
            .and_then(|p| p.checked_add(value_len))
            .filter(|&e| e <= data_end)
        else {
            return bad(format!("entry at byte {at} runs past the block's data"));
        };
        key.truncate(shared);
        key.extend_from_slice(&b[pos..pos + unshared]);
        if out.last().is_some_and(|(prev, _)| *prev >= key) {
            return bad(format!(
                "entry at byte {at}: keys are not in increasing order"
            ));
        }
        if shared == 0 {
            starts.push(at);
        }
        out.push((key.clone(), b[pos + unshared..end].to_vec()));
        pos = end;
    }
    // Every restart point starts an entry with a whole key (LevelDB's seek relies on it).
    // (An empty block, as TensorFlow's metaindex, has the one restart point 0.)
    let whole = |r: &usize| starts.contains(r) || (out.is_empty() && *r == 0);
    if let Some(r) = restarts.iter().find(|r| !whole(r)) {
        return bad(format!(
            "restart point {r} is not the start of a whole-key entry"
        ));
    }
    if !out.is_empty() && restarts.first() != Some(&0) {
        return bad("the first restart point is not 0".into());
    }
    Ok(out)
}

/// Every (key, value) of the table in `file`, in key order.
pub fn read_table(file: &[u8]) -> Result<Vec<Entry>, TableError> {
    if file.len() < FOOTER_LEN {
        return fail(
            "footer",
            TableErrorKind::Truncated(format!(
                "{} bytes, shorter than the 48-byte footer",
                file.len()
            )),
        );
    }
    let footer = &file[file.len() - FOOTER_LEN..];
    let magic = u64::from_le_bytes(footer[40..].try_into().unwrap());
    if magic != TABLE_MAGIC {
        return fail(
            "footer",
            TableErrorKind::Truncated(format!(
                "the last 8 bytes are {magic:#018x}, not the table magic {TABLE_MAGIC:#018x} (the file is truncated or not a table)"
            )),
        );
    }
    let mut pos = 0;
    let (Some(meta), Some(index)) = (handle(footer, &mut pos), handle(footer, &mut pos)) else {
        return fail(
            "footer",
            TableErrorKind::Format("its block handles do not parse".into()),
        );
    };
    if pos > 40 {
        return fail(
            "footer",
            TableErrorKind::Format("its block handles overrun 40 bytes".into()),
        );
    }
    entries(block(file, meta, "metaindex block")?, "metaindex block")?;
    let index_entries = entries(block(file, index, "index block")?, "index block")?;
    let mut out: Vec<Entry> = Vec::new();
    for (last_key, h) in index_entries {
        let mut p = 0;
        let h = handle(&h, &mut p).filter(|_| p == h.len());
        let Some(h) = h else {
            return fail(
                "index block",
                TableErrorKind::Format("a block handle does not parse".into()),
            );
        };
        let place = format!("data block at byte {}", h.offset);
        let es = entries(block(file, h, &place)?, &place)?;
        if let (Some((first, _)), Some((prev, _))) = (es.first(), out.last())
            && first <= prev
        {
            return fail(
                &place,
                TableErrorKind::Format("keys are not in increasing order across blocks".into()),
            );
        }
        if es.last().is_some_and(|(k, _)| *k > last_key) {
            return fail(
                &place,
                TableErrorKind::Format("a key is past its index entry".into()),
            );
        }
        out.extend(es);
    }
    Ok(out)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    fn put_varint(out: &mut Vec<u8>, mut v: u64) {
        while v >= 0x80 {
            out.push(v as u8 | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }

    /// One block of `kvs` (sorted), a restart every `interval` entries.
    fn build_block(kvs: &[(&[u8], &[u8])], interval: usize) -> Vec<u8> {
        let mut b = Vec::new();
        let mut restarts = Vec::new();
        let mut prev: &[u8] = &[];
        for (i, (k, v)) in kvs.iter().enumerate() {
            let shared = if i % interval == 0 {
                restarts.push(b.len() as u32);
                0
            } else {
                prev.iter()
                    .zip(k.iter())
                    .take_while(|(a, c)| a == c)
                    .count()
            };
            put_varint(&mut b, shared as u64);
            put_varint(&mut b, (k.len() - shared) as u64);
            put_varint(&mut b, v.len() as u64);
            b.extend_from_slice(&k[shared..]);
            b.extend_from_slice(v);
            prev = k;
        }
        if restarts.is_empty() {
            restarts.push(0);
        }
        for r in &restarts {
            b.extend(r.to_le_bytes());
        }
        b.extend((restarts.len() as u32).to_le_bytes());
        b
    }

    fn append_block(file: &mut Vec<u8>, block: &[u8]) -> Vec<u8> {
        let mut h = Vec::new();
        put_varint(&mut h, file.len() as u64);
        put_varint(&mut h, block.len() as u64);
        file.extend_from_slice(block);
        file.push(0);
        let crc = crc32c::mask(crc32c::extend(crc32c::crc32c(block), &[0]));
        file.extend(crc.to_le_bytes());
        h
    }

    /// A table of `kvs` (sorted) in data blocks of `per_block` entries.
    pub(crate) fn build_table(kvs: &[(&[u8], &[u8])], per_block: usize) -> Vec<u8> {
        let mut file = Vec::new();
        let mut index = Vec::new();
        let mut handles = Vec::new();
        for chunk in kvs.chunks(per_block) {
            let h = append_block(&mut file, &build_block(chunk, 2));
            handles.push((chunk.last().unwrap().0.to_vec(), h));
        }
        let meta = append_block(&mut file, &build_block(&[], 16));
        for (k, h) in &handles {
            index.push((k.as_slice(), h.as_slice()));
        }
        let index = append_block(&mut file, &build_block(&index, 1));
        let mut footer = Vec::new();
        footer.extend(meta);
        footer.extend(index);
        footer.resize(40, 0);
        footer.extend(TABLE_MAGIC.to_le_bytes());
        file.extend(footer);
        file
    }

    #[test]
    fn a_hand_built_table_reads_back_with_shared_prefixes() {
        let kvs: Vec<(&[u8], &[u8])> = vec![
            (b"", b"header"),
            (b"model/a/kernel", b"1"),
            (b"model/a/kernel/m", b"22"),
            (b"model/b", b""),
            (b"zz", b"333"),
        ];
        let table = build_table(&kvs, 2);
        let got = read_table(&table).unwrap();
        let want: Vec<_> = kvs.iter().map(|(k, v)| (k.to_vec(), v.to_vec())).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn a_flipped_byte_or_a_cut_file_is_named() {
        let kvs: Vec<(&[u8], &[u8])> = vec![(b"a", b"x"), (b"b", b"y")];
        let table = build_table(&kvs, 1);
        let mut bad = table.clone();
        bad[3] ^= 1; // inside the first data block
        let e = read_table(&bad).unwrap_err();
        assert_eq!(e.place, "data block at byte 0");
        assert!(matches!(e.kind, TableErrorKind::Checksum(_)), "{e:?}");
        let e = read_table(&table[..table.len() - 1]).unwrap_err();
        assert_eq!(e.place, "footer");
        assert!(matches!(e.kind, TableErrorKind::Truncated(_)), "{e:?}");
    }
}
