// Local SQNR of every tensor under the built model's quantization, on held-out scene 3.
use quadbev_host::float::{Executor, Sequence};
use quadbev_host::frames::scene_frames;
use quadbev_host::graph::NetConfig;
use quadbev_host::int8::build::Recipe;
fn main() {
    let r = Recipe::builtin(NetConfig::tiny());
    let net = r.float_net().unwrap();
    let m = r.build(&net).unwrap();
    let frames = scene_frames(3, 4, &net.rig).unwrap();
    let ex = Executor::new(&net.graph, &net.weights, &net.tables).unwrap();
    let mut seq = Sequence::new();
    let mut acc: std::collections::BTreeMap<String, (f64, f64, f64)> = Default::default();
    for f in &frames {
        let out = ex
            .run(&seq.inputs(&net.graph, f.images.clone(), &f.pose), true)
            .unwrap();
        seq.push(&net.graph, out.values["bev_curr"].clone(), f.pose);
        for (t, q) in m.graph.quant.iter().enumerate() {
            let Some(q) = q else { continue };
            let name = &net.graph.tensors[t].name;
            let Some(v) = out.values.get(name) else {
                continue;
            };
            let e = acc.entry(name.clone()).or_default();
            for &x in v {
                let d = q.dequantize(q.quantize(x as f64).unwrap());
                e.0 += (x as f64).powi(2);
                e.1 += (x as f64 - d).powi(2);
                if (x as f64 - d).abs() > q.scale {
                    e.2 += 1.0;
                }
            }
            e.2 = e.2;
        }
    }
    let mut v: Vec<_> = acc
        .iter()
        .map(|(k, e)| (10.0 * (e.0 / e.1).log10(), k.clone(), e.2))
        .collect();
    v.sort_by(|a, b| a.0.partial_cmp(&b.0).unwrap());
    for (s, k, clipped) in v.iter().take(25) {
        println!("{k:<36} local {s:6.2} dB clipped {clipped}");
    }
}
