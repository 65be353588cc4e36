//! Full-size depth network forward passes at 640x192, batch 1 (`RAYON_NUM_THREADS`,
//! default 2). Reference on this kind of machine (from the issue): PyTorch eager CPU, the
//! official network, 2 threads, about 1.9-2.1 s per image.

use burn::tensor::{Device, Distribution, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use swindepth::model::dcmnet::DcmConfig;
use swindepth::model::resnet::ResnetLayers;
use swindepth::model::swin::SwinConfig;
use swindepth::model::unet::UnetDecoder;

fn networks(c: &mut Criterion) {
    let n = std::env::var("RAYON_NUM_THREADS").ok().and_then(|v| v.parse().ok()).unwrap_or(2);
    let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
    let dev = Device::flex();
    let x = Tensor::<4>::random([1, 3, 192, 640], Distribution::Uniform(0.0, 1.0), &dev);
    let mut group = c.benchmark_group("depth_network_640x192_b1");
    group.sample_size(10);
    let (enc, dec) = (SwinConfig::swindepth().init(&dev), DcmConfig::swindepth().init(&dev));
    group.bench_function("swindepth_encoder", |b| b.iter(|| enc.forward(x.clone()).pop().unwrap().into_data()));
    group
        .bench_function("swindepth_forward", |b| b.iter(|| dec.forward(&enc.forward(x.clone())).remove(0).into_data()));
    let (r18, unet) = (ResnetLayers::R18.init(1, &dev), UnetDecoder::new(&ResnetLayers::R18.num_ch_enc(), &dev));
    group.bench_function("monodepth2_r18_forward", |b| {
        b.iter(|| unet.forward(&r18.forward(x.clone()), [192, 640]).remove(0).into_data())
    });
    group.finish();
}

criterion_group!(benches, networks);
criterion_main!(benches);
