"""QuadBEV training: the network in PyTorch under the Rust weight names (`net`), the data the
`quadbev dataset` command writes (`data`), the head targets and the paper's losses (`targets`,
`losses`), and the training recipe (`train`)."""
