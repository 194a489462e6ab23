//! `taskseq fk`: forward kinematics and Jacobians of a URDF chain at one configuration, as JSON.

use std::path::Path;

use serde_json::{Value, json};
use taskseq_core::robot::{Chain, ChainOptions};

use crate::failure::{Failure, usage};
use crate::terminal::print_json;

/// Prints the chain's FK and Jacobians at `q` (comma-separated values in chain order).
pub fn run(urdf: &Path, base: &str, tip: &str, q: &str) -> Result<(), Failure> {
    let chain = Chain::from_urdf_file(urdf, base, tip, &ChainOptions::default())?;
    let values: Vec<f64> = q
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .enumerate()
        .map(|(i, s)| {
            s.trim().parse::<f64>().map_err(|_| {
                usage(format!(
                    "--q: value {} ('{}') is not a number",
                    i + 1,
                    s.trim()
                ))
            })
        })
        .collect::<Result<_, _>>()?;
    let mut ws = chain.workspace();
    chain
        .fk_jacobian(&values, &mut ws)
        .map_err(|e| usage(format!("--q: {e}")))?;
    let rows = |m: &dyn Fn(usize, usize) -> f64, r: usize, c: usize| -> Value {
        Value::Array(
            (0..r)
                .map(|i| json!((0..c).map(|j| m(i, j)).collect::<Vec<_>>()))
                .collect(),
        )
    };
    let d = chain.dof();
    let full = ws.jacobian_full();
    print_json(&json!({
        "joint_names": chain.joint_names(),
        "position": ws.position.as_slice(),
        "rotation": rows(&|i, j| ws.rotation[(i, j)], 3, 3),
        "jacobian": rows(&|i, j| ws.jacobian[(i, j)], 3, d),
        "jacobian_full": rows(&|i, j| full[(i, j)], 6, d),
    }))
}
