//! LZ4 frames (the format `rosbag` writes lz4 chunks in, lz4's "Frame format" description)
//! decoded block by block straight into the chunk's buffer: a streaming decoder decodes each
//! block into a buffer of its own and copies it out, which at a gigabyte a second is a
//! large part of the work. Every checksum the frame carries is verified.

use lz4_flex::block::{decompress_into, decompress_into_with_dict};
use std::hash::Hasher;

use twox_hash::XxHash32;

const MAGIC: u32 = 0x184D_2204;
const SKIPPABLE: std::ops::RangeInclusive<u32> = 0x184D_2A50..=0x184D_2A5F;
const FLG_VERSION_MASK: u8 = 0b1100_0000;
const FLG_VERSION_01: u8 = 0b0100_0000;
const FLG_INDEPENDENT: u8 = 0b0010_0000;
const FLG_BLOCK_CHECKSUM: u8 = 0b0001_0000;
const FLG_CONTENT_SIZE: u8 = 0b0000_1000;
const FLG_CONTENT_CHECKSUM: u8 = 0b0000_0100;
const FLG_DICT_ID: u8 = 0b0000_0001;
/// Linked blocks may refer back this far into what came before.
const WINDOW: usize = 64 * 1024;

fn u32_at(src: &[u8], at: usize, what: &str) -> Result<u32, String> {
    src.get(at..at + 4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4")))
        .ok_or_else(|| format!("lz4: {what} at byte {at} runs past the end ({} bytes)", src.len()))
}

/// Whether `src` starts with a frame of independent blocks (as `rosbag record` writes
/// them), which decode straight into place; linked blocks decode faster through lz4_flex's
/// streaming decoder, whose window keeps the blocks they refer to in one buffer.
pub fn independent_blocks(src: &[u8]) -> bool {
    u32_at(src, 0, "frame magic").is_ok_and(|m| m == MAGIC) && src.get(4).is_some_and(|flg| flg & FLG_INDEPENDENT != 0)
}

/// Decodes the frames of `src` (skippable frames skipped) into `out`, which they must fill
/// exactly.
pub fn decompress_frames(src: &[u8], out: &mut [u8]) -> Result<(), String> {
    let (mut at, mut filled) = (0usize, 0usize);
    while at < src.len() {
        let magic = u32_at(src, at, "frame magic")?;
        if SKIPPABLE.contains(&magic) {
            let len = u32_at(src, at + 4, "skippable frame size")? as usize;
            at = at.checked_add(8 + len).filter(|&e| e <= src.len()).ok_or_else(|| format!("lz4: skippable frame at byte {at} runs past the end"))?;
            continue;
        }
        if magic != MAGIC {
            return Err(format!("lz4: frame magic {magic:#010x} at byte {at}, expected {MAGIC:#010x}"));
        }
        let (next, written) = decode_frame(src, at, out, filled)?;
        at = next;
        filled += written;
    }
    if filled != out.len() {
        return Err(format!("decompressed to {filled} bytes, the chunk header says {}", out.len()));
    }
    Ok(())
}

/// One frame starting at `at`, written from `out[filled..]`; returns where the next frame
/// starts and the bytes written.
fn decode_frame(src: &[u8], start: usize, out: &mut [u8], filled: usize) -> Result<(usize, usize), String> {
    let bytes =
        |at: usize, n: usize, what: &str| src.get(at..at + n).ok_or_else(|| format!("lz4: {what} at byte {at} runs past the end ({} bytes)", src.len()));
    let descriptor_at = start + 4;
    let flg = bytes(descriptor_at, 1, "frame descriptor")?[0];
    if flg & FLG_VERSION_MASK != FLG_VERSION_01 {
        return Err(format!("lz4: frame at byte {start} has version bits {:#04x}, expected 01", flg >> 6));
    }
    let bd = bytes(descriptor_at + 1, 1, "frame descriptor")?[0];
    let block_max = match (bd >> 4) & 0b111 {
        4 => 64 << 10,
        5 => 256 << 10,
        6 => 1 << 20,
        7 => 4 << 20,
        other => return Err(format!("lz4: frame at byte {start} declares block size code {other}, expected 4..7")),
    };
    let mut header_len = 2;
    let content_size = if flg & FLG_CONTENT_SIZE != 0 {
        header_len += 8;
        Some(u64::from_le_bytes(bytes(descriptor_at + 2, 8, "content size")?.try_into().expect("8")))
    } else {
        None
    };
    if flg & FLG_DICT_ID != 0 {
        return Err(format!("lz4: frame at byte {start} needs a dictionary, which a bag cannot carry"));
    }
    let descriptor = bytes(descriptor_at, header_len, "frame descriptor")?;
    let checksum = bytes(descriptor_at + header_len, 1, "header checksum")?[0];
    if (XxHash32::oneshot(0, descriptor) >> 8) as u8 != checksum {
        return Err(format!("lz4: frame at byte {start}: header checksum mismatch"));
    }
    let mut at = descriptor_at + header_len + 1;
    let frame_out = filled;
    let mut pos = filled;
    // The content checksum is taken block by block, while each block is still in cache.
    let mut content = (flg & FLG_CONTENT_CHECKSUM != 0).then(|| XxHash32::with_seed(0));
    loop {
        let word = u32_at(src, at, "block size")?;
        at += 4;
        if word == 0 {
            break; // end mark
        }
        let stored = word & 0x8000_0000 != 0;
        let len = (word & 0x7FFF_FFFF) as usize;
        let block = bytes(at, len, "block")?;
        if flg & FLG_BLOCK_CHECKSUM != 0 {
            let sum = u32_at(src, at + len, "block checksum")?;
            if XxHash32::oneshot(0, block) != sum {
                return Err(format!("lz4: block at byte {at}: checksum mismatch"));
            }
        }
        let room = (out.len() - pos).min(block_max);
        let n = if stored {
            if len > room {
                return Err(format!("lz4: stored block at byte {at} of {len} bytes, more than the {room} left"));
            }
            out[pos..pos + len].copy_from_slice(block);
            len
        } else if flg & FLG_INDEPENDENT != 0 || pos == frame_out {
            decompress_into(block, &mut out[pos..pos + room]).map_err(|e| format!("lz4: block at byte {at}: {e}"))?
        } else {
            let (before, after) = out.split_at_mut(pos);
            let dict = &before[pos.saturating_sub(WINDOW).max(frame_out)..];
            decompress_into_with_dict(block, &mut after[..room], dict).map_err(|e| format!("lz4: block at byte {at}: {e}"))?
        };
        if let Some(h) = content.as_mut() {
            h.write(&out[pos..pos + n]);
        }
        pos += n;
        at += len + if flg & FLG_BLOCK_CHECKSUM != 0 { 4 } else { 0 };
    }
    let written = pos - frame_out;
    if content_size.is_some_and(|c| c != written as u64) {
        return Err(format!("lz4: frame at byte {start} declares {} bytes and holds {written}", content_size.unwrap_or(0)));
    }
    if let Some(h) = content {
        let sum = u32_at(src, at, "content checksum")?;
        at += 4;
        if h.finish_32() != sum {
            return Err(format!("lz4: frame at byte {start}: content checksum mismatch"));
        }
    }
    Ok((at, written))
}

#[cfg(test)]
mod tests {
    use super::decompress_frames;
    use std::io::Write;

    fn frame(data: &[u8], info: lz4_flex::frame::FrameInfo) -> Vec<u8> {
        let mut enc = lz4_flex::frame::FrameEncoder::with_frame_info(info, Vec::new());
        enc.write_all(data).unwrap();
        enc.finish().unwrap()
    }

    fn sample(n: usize) -> Vec<u8> {
        // Compressible and not: repeats with a drifting counter.
        (0..n).map(|i| if i % 1000 < 700 { (i % 17) as u8 } else { (i as u32).wrapping_mul(2654435761).to_le_bytes()[1] }).collect()
    }

    #[test]
    fn decodes_what_lz4_flex_encodes_in_every_block_mode() {
        use lz4_flex::frame::{BlockMode, BlockSize, FrameInfo};
        let data = sample(3_000_000);
        for (mode, size, content_checksum, block_checksums) in [
            (BlockMode::Linked, BlockSize::Max64KB, true, false),
            (BlockMode::Independent, BlockSize::Max256KB, false, true),
            (BlockMode::Linked, BlockSize::Max4MB, true, true),
        ] {
            let info = FrameInfo::new().block_mode(mode).block_size(size).content_checksum(content_checksum).block_checksums(block_checksums);
            let src = frame(&data, info);
            let mut out = vec![0u8; data.len()];
            decompress_frames(&src, &mut out).unwrap();
            assert!(out == data, "{mode:?} {size:?}");
            // Two frames back to back fill one buffer.
            let two = [src.clone(), src.clone()].concat();
            let mut out2 = vec![0u8; 2 * data.len()];
            decompress_frames(&two, &mut out2).unwrap();
            assert!(out2[..data.len()] == data[..] && out2[data.len()..] == data[..]);
            // A size that is not what the frame holds, and damage, are errors.
            assert!(decompress_frames(&src, &mut vec![0u8; data.len() + 1]).unwrap_err().contains("decompressed to"));
            assert!(decompress_frames(&src, &mut vec![0u8; data.len() - 1]).is_err());
            let mut bad = src.clone();
            let mid = bad.len() / 2;
            bad[mid] ^= 0x55;
            assert!(decompress_frames(&bad, &mut out).is_err() || !content_checksum && !block_checksums);
            assert!(decompress_frames(&src[..src.len() - 3], &mut out).is_err());
        }
    }
}
