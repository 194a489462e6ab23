//! Fuzzes the schedule parser and validator: any bytes must give Ok or Err, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(cfg) = taskseq_core::plan::schedule::PlanConfig::from_json(text, None, std::path::Path::new("/nonexistent")) {
            let _ = cfg.time.n_steps();
            let _ = taskseq_core::plan::prepare(&cfg);
        }
    }
});
