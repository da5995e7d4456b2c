//! The kernel table over the built-in `tiny` INT8 model: the kernel every op runs on this CPU
//! (`op 17 conv2d -> avx2`, printed with `--nocapture`), the conv scratch per target (the
//! ECU's counts its own path only, the host's every x86 path as well; the firmware stand-in's
//! too), and the same bytes from the detected table and the portable one (the ECU's choice)
//! over a whole frame.

use quadbev_core::exec::blob::LoadBuffers;
use quadbev_core::exec::graph::Elem;
use quadbev_core::exec::{op_kernel, scratch_i16_for, Engine, HeadMask, Input};
use quadbev_core::kernels::table::{Family, Kernel, KernelTable, Target};
use quadbev_core::model::Blob;
use quadbev_host::blob::AlignedBlob;
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::Recipe;

/// The tiny model's blob (one calibration frame: the geometry, which is all the scratch and
/// the kernel choice depend on, is the quantizer's default one).
fn tiny_blob() -> AlignedBlob {
    let mut r = Recipe::builtin(NetConfig::tiny());
    r.calib_scenes = 1;
    r.calib_frames = 1;
    let net = r.float_net().unwrap();
    AlignedBlob::from_bytes(&r.build(&net).unwrap().blob)
}

#[test]
fn tiny_model_kernels_scratch_and_bytes_per_table() {
    let aligned = tiny_blob();
    let blob = Blob::parse(aligned.as_bytes()).unwrap();
    let mut buffers = LoadBuffers::for_blob(&blob).unwrap();
    let model = buffers.load(&blob).unwrap();

    // Scratch: the model's own number is its compile target's; the portable-only target's
    // counts the portable path only and is never larger than x86-64's; the ECU's (thumbv7em)
    // counts the DSP path too, whose packing keeps one i16 of alignment slack.
    let ecu = scratch_i16_for(&model, Target::Portable).unwrap();
    let x86 = scratch_i16_for(&model, Target::X86_64).unwrap();
    let m7 = scratch_i16_for(&model, Target::Thumbv7em).unwrap();
    assert!(ecu < m7 && m7 <= ecu + 1, "portable {ecu} thumbv7em {m7}");
    eprintln!("tiny conv scratch: thumbv7em (portable + DSP) {m7} i16");
    // AArch64 counts its NEON (i16 packing) and dot product (s8 quad packing) paths too.
    let a64 = scratch_i16_for(&model, Target::Aarch64).unwrap();
    assert!(ecu <= a64, "portable {ecu} aarch64 {a64}");
    eprintln!("tiny conv scratch: aarch64 (portable + NEON + dot product) {a64} i16");
    assert_eq!(
        scratch_i16_for(&model, Target::current()).unwrap(),
        model.scratch_i16()
    );
    assert!(0 < ecu && ecu <= x86, "ecu {ecu} x86 {x86}");
    eprintln!(
        "tiny conv scratch: portable target {ecu} i16 = {} bytes, x86-64 {x86} i16 = {} bytes",
        2 * ecu,
        2 * x86
    );

    // Every op's kernel, with the detected table and the portable one.
    let detected = KernelTable::detect();
    let portable = KernelTable::portable();
    let mut convs = 0;
    for s in 0..model.op_count() {
        let (family, kernel) = op_kernel(&model, &detected, s).unwrap();
        assert!(kernel.available(), "op {s}");
        assert!(
            Target::current().kernels(family).contains(&kernel),
            "op {s}"
        );
        let (f2, k2) = op_kernel(&model, &portable, s).unwrap();
        assert_eq!(f2, family);
        assert!(matches!(k2, Kernel::Portable | Kernel::Generic), "op {s}");
        convs += matches!(family, Family::Conv2d(_)) as usize;
        eprintln!("op {s} {} -> {}", family.name(), kernel.name());
    }
    assert!(convs > 0);

    // One frame through both tables: the same bytes in every head output.
    let frame = &scene_frames(
        3,
        1,
        &quadbev_host::rig::Rig::nuscenes_like(
            NetConfig::tiny().image_w as u32,
            NetConfig::tiny().image_h as u32,
        ),
    )
    .unwrap()[0];
    let run = |table: KernelTable| -> Vec<Vec<i8>> {
        let mut buffers = LoadBuffers::for_blob(&blob).unwrap();
        let model = buffers.load(&blob).unwrap();
        let align = model.arena_align();
        let mut storage = vec![0i8; model.arena_bytes() + align];
        let start = storage.as_ptr().align_offset(align).min(align);
        let arena = &mut storage[start..start + model.arena_bytes()];
        let mut scratch = vec![0i16; model.scratch_i16()];
        let mut e = Engine::new(model, arena, &mut scratch).unwrap();
        e.set_kernels(table);
        assert_eq!(e.kernels(), &table);
        // The camera pixels, then all-zero warp grids: deterministic inputs.
        let grids: Vec<Vec<i32>> = (1..model.input_count())
            .map(|k| {
                let t = model.tensor(model.input(k).unwrap()).unwrap();
                assert_eq!(t.elem, Elem::I32);
                vec![0i32; t.len / 4]
            })
            .collect();
        let mut inputs = vec![Input::Pixels(&frame.pixels_nhwc)];
        inputs.extend(grids.iter().map(|g| Input::I32(g)));
        e.run_frame(&inputs, HeadMask::ALL).unwrap();
        (0..model.output_count())
            .map(|k| e.tensor(model.output(k).unwrap()).unwrap().to_vec())
            .collect()
    };
    assert_eq!(run(detected), run(portable));
}

#[test]
fn stand_in_conv_scratch_per_target() {
    let case = quadbev_host::firmware_case::FirmwareCase::stand_in().unwrap();
    let aligned = AlignedBlob::from_bytes(&case.blob);
    let blob = Blob::parse(aligned.as_bytes()).unwrap();
    let mut buffers = LoadBuffers::for_blob(&blob).unwrap();
    let model = buffers.load(&blob).unwrap();
    let ecu = scratch_i16_for(&model, Target::Portable).unwrap();
    let x86 = scratch_i16_for(&model, Target::X86_64).unwrap();
    let m7 = scratch_i16_for(&model, Target::Thumbv7em).unwrap();
    assert!(ecu < m7 && m7 <= ecu + 1, "portable {ecu} thumbv7em {m7}");
    assert_eq!(
        scratch_i16_for(&model, Target::current()).unwrap(),
        model.scratch_i16()
    );
    assert!(0 < ecu && ecu <= x86, "ecu {ecu} x86 {x86}");
    eprintln!(
        "stand-in conv scratch: portable target {ecu} i16 = {} bytes, x86-64 {x86} i16 = {} bytes",
        2 * ecu,
        2 * x86
    );
}
