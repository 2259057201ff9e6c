//! The pixel tiles whose rays are traced together: [`TILE`] x [`TILE`] pixels, one [`PACKET`]
//! of rays, in bands of [`TILE`] rows (the unit of parallel work of a view).

use std::ops::Range;

use crate::PACKET;

/// Side of a tile, pixels.
pub const TILE: usize = 4;
const _: () = assert!(TILE * TILE == PACKET);

/// Number of bands of an image `height` rows high.
pub(crate) fn bands(height: usize) -> usize {
    height.div_ceil(TILE)
}

/// The rows of band `band` of an image `height` rows high (fewer in the last band).
pub(crate) fn band_rows(band: usize, height: usize) -> Range<usize> {
    band * TILE..((band + 1) * TILE).min(height)
}

/// The tiles of the band `rows` of an image `width` wide, left to right, each as its pixels
/// (column, row), row-major.
pub(crate) fn band_tiles(
    rows: Range<usize>,
    width: usize,
) -> impl Iterator<Item = impl Iterator<Item = (usize, usize)>> {
    (0..width).step_by(TILE).map(move |tx| {
        rows.clone()
            .flat_map(move |j| (tx..(tx + TILE).min(width)).map(move |i| (i, j)))
    })
}

/// Every pixel (column, row) of a `width x height` image in the order the renderer traces
/// them: band by band, tile by tile, row-major inside a tile.
pub fn tile_order(width: usize, height: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..bands(height)).flat_map(move |b| band_tiles(band_rows(b, height), width).flatten())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 6x5 image: tiles of 4x4, 2x4, 4x1 and 2x1 pixels, in that order, each row-major, every
    /// pixel once.
    #[test]
    fn tile_order_visits_every_pixel_once_tile_by_tile() {
        let order: Vec<(usize, usize)> = tile_order(6, 5).collect();
        assert_eq!(order.len(), 30);
        let unique: std::collections::BTreeSet<_> = order.iter().collect();
        assert_eq!(unique.len(), 30);
        assert_eq!(&order[..5], &[(0, 0), (1, 0), (2, 0), (3, 0), (0, 1)]);
        assert_eq!(&order[16..19], &[(4, 0), (5, 0), (4, 1)]);
        assert_eq!(
            &order[24..],
            &[(0, 4), (1, 4), (2, 4), (3, 4), (4, 4), (5, 4)]
        );
    }
}
