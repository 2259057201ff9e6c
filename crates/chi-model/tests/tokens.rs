//! The positional-embedding grid resizing against hand-computed half-pixel bilinear values.

use candle_core::{Device, Tensor};
use chi_model::tokens::resize_grid_table;

const DEV: Device = Device::Cpu;

#[test]
fn grid_tables_resize_like_half_pixel_bilinear() {
    // a 2 x 4 grid whose single channel is the column index
    let table = Tensor::new(
        &[[0f32], [1.0], [2.0], [3.0], [0.0], [1.0], [2.0], [3.0]],
        &DEV,
    )
    .unwrap();
    assert_eq!(
        resize_grid_table(&table, (2, 4), (2, 4))
            .unwrap()
            .to_vec2::<f32>()
            .unwrap(),
        table.to_vec2::<f32>().unwrap()
    );
    let out: Vec<f32> = resize_grid_table(&table, (2, 4), (3, 8))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(out.len(), 24);
    for (i, v) in out.iter().enumerate() {
        let o = (i % 8) as f32;
        let expect = ((o + 0.5) / 2.0 - 0.5).clamp(0.0, 3.0);
        assert!((v - expect).abs() < 1e-6, "entry {i}: {v} vs {expect}");
    }
}
