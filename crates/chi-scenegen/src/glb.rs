//! The GLB binary container: header, JSON chunk and BIN chunk.

use crate::SceneGenError;

const MAGIC: &[u8; 4] = b"glTF";
const VERSION: u32 = 2;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const HEADER_BYTES: usize = 12;
const CHUNK_HEADER_BYTES: usize = 8;

/// Packs glTF JSON text and its binary buffer into GLB bytes.
pub(crate) fn pack(json: &[u8], bin: &[u8]) -> Result<Vec<u8>, SceneGenError> {
    let json_len = json.len().next_multiple_of(4);
    let bin_len = bin.len().next_multiple_of(4);
    let total = HEADER_BYTES + 2 * CHUNK_HEADER_BYTES + json_len + bin_len;
    let too_large = || SceneGenError::TooLarge {
        bytes: total as u64,
    };
    let total_u32 = u32::try_from(total).map_err(|_| too_large())?;
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&total_u32.to_le_bytes());
    for (kind, data, padded, fill) in [
        (CHUNK_JSON, json, json_len, b' '),
        (CHUNK_BIN, bin, bin_len, 0),
    ] {
        out.extend_from_slice(&(padded as u32).to_le_bytes());
        out.extend_from_slice(&kind.to_le_bytes());
        out.extend_from_slice(data);
        out.resize(out.len() + padded - data.len(), fill);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chunks_are_aligned_and_lengths_consistent() {
        let glb = pack(b"{\"a\":1}", &[1, 2, 3, 4, 5]).unwrap();
        assert_eq!(&glb[..4], MAGIC);
        assert_eq!(
            u32::from_le_bytes(glb[8..12].try_into().unwrap()) as usize,
            glb.len()
        );
        assert_eq!(glb.len() % 4, 0);
        let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
        assert_eq!(json_len, 8);
        assert_eq!(&glb[20..28], b"{\"a\":1} ");
    }
}
