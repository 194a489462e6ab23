//! Fuzzes URDF loading (the XML pass, urdf-rs, the checks) and chain building, with one FK pass: never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use taskseq_core::robot::{Chain, ChainOptions};

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        for (base, tip) in [("base", "tool"), ("a", "b"), ("base", "l3")] {
            if let Ok(chain) = Chain::from_urdf_str(text, base, tip, &ChainOptions::default()) {
                let mut ws = chain.workspace();
                let q = vec![0.3; chain.dof()];
                let _ = chain.fk_jacobian(&q, &mut ws);
            }
        }
    }
});
