//! Load time of a model blob: `Blob::parse` of a blob with 8 MiB of weights (dominated by the
//! CRC-32 of every payload) and plain CRC-32 throughput.
//!
//! Run: `cargo bench --bench blob -- --warm-up-time 1 --measurement-time 3`

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use quadbev_core::fixed_point::Rounding;
use quadbev_core::model::crc::crc32;
use quadbev_core::model::{Blob, LoadOptions, SectionKind};
use quadbev_host::blob::{AlignedBlob, BlobWriter};
use std::hint::black_box;

const WEIGHT_BYTES: usize = 8 << 20;

fn bench(c: &mut Criterion) {
    let weights: Vec<i8> = (0..WEIGHT_BYTES).map(|i| (i * 31 % 251) as i8).collect();
    let biases: Vec<i32> = (0..65536).collect();
    let mut w = BlobWriter::new(Rounding::Double);
    w.add_array(SectionKind::Weights, &weights, 16)
        .add_array(SectionKind::Biases, &biases, 16);
    let bytes = w.finish().expect("blob");
    let aligned = AlignedBlob::from_bytes(&bytes);
    let opts = LoadOptions {
        required: &[SectionKind::Weights],
        allow_trailing: false,
    };
    let mut g = c.benchmark_group("blob");
    g.throughput(Throughput::Bytes(bytes.len() as u64));
    g.sample_size(20);
    g.bench_function("parse_8MiB", |b| {
        b.iter(|| Blob::parse_with(black_box(aligned.as_bytes()), &opts).map(|b| b.align()))
    });
    g.bench_function("crc32_8MiB", |b| b.iter(|| crc32(black_box(&bytes))));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
