//! The check that a loaded model has the policy's interface (names, element types,
//! shapes, metadata), on plain descriptions of its tensors so that it is unit-tested without
//! ONNX Runtime.

use super::encode::{CHANNELS, SCALARS};
use super::error::{PolicyError, TensorMismatch, TensorRole};
use super::net::ACTIONS;
use std::path::Path;

/// One dimension of a model tensor as ONNX Runtime reports it.
///
/// Exists to tell the dynamic batch (any symbol) from fixed sizes without `ort`'s `-1`
/// convention leaking into the checks and messages.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Dim {
    Fixed(i64),
    /// A dynamic dimension with its symbol (empty when unnamed).
    Dynamic(String),
}

/// A model input or output reduced to what the interface check needs: a pure value, so that
/// the check can be unit-tested without ONNX Runtime.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct TensorDesc {
    pub(crate) name: String,
    /// Element type (`float32`, `int64`, ...) of a tensor, or a description of a non-tensor.
    pub(crate) ty: String,
    /// `None` for a non-tensor value (sequence, map, optional).
    pub(crate) dims: Option<Vec<Dim>>,
}

impl TensorDesc {
    /// `float32 [batch, 3, 11, 11]`; unnamed dynamic dimensions print as `?`.
    fn describe(&self) -> String {
        match &self.dims {
            None => format!("{} (not a tensor)", self.ty),
            Some(dims) => {
                let dims: Vec<String> = dims
                    .iter()
                    .map(|d| match d {
                        Dim::Fixed(n) => n.to_string(),
                        Dim::Dynamic(s) if s.is_empty() => "?".to_string(),
                        Dim::Dynamic(s) => s.clone(),
                    })
                    .collect();
                format!("{} [{}]", self.ty, dims.join(", "))
            }
        }
    }

    /// The fixed size of dimension `i` of a float32 tensor of rank `rank`.
    fn fixed(&self, rank: usize, i: usize) -> Option<i64> {
        match self.dims.as_deref() {
            Some(dims) if self.ty == "float32" && dims.len() == rank => match dims[i] {
                Dim::Fixed(n) => Some(n),
                Dim::Dynamic(_) => None,
            },
            _ => None,
        }
    }
}

/// One expected dimension of the policy's interface.
///
/// Exists because W and H are not constants: they are read from the model and must then be
/// the same everywhere they appear (`obs` twice, `hidden` and `hidden_out`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Want {
    /// The batch: must be dynamic (a model exported with a fixed batch cannot serve a fleet).
    Batch,
    Fixed(usize),
    /// The window W, odd, read from `obs`.
    Window,
    /// The hidden size H, read from `hidden`.
    Hidden,
}

/// The policy's interface: (name, expected dims), all float32.
const INPUTS: [(&str, &[Want]); 3] = [
    (
        "obs",
        &[
            Want::Batch,
            Want::Fixed(CHANNELS),
            Want::Window,
            Want::Window,
        ],
    ),
    ("scalars", &[Want::Batch, Want::Fixed(SCALARS)]),
    ("hidden", &[Want::Batch, Want::Hidden]),
];
const OUTPUTS: [(&str, &[Want]); 3] = [
    ("logits", &[Want::Batch, Want::Fixed(ACTIONS)]),
    ("value", &[Want::Batch, Want::Fixed(1)]),
    ("hidden_out", &[Want::Batch, Want::Hidden]),
];

/// Window and hidden size of a model whose interface checked out: what the rest of the load
/// (metadata cross-check) and [`PolicyModel`] need from the check.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Interface {
    pub(crate) window: usize,
    pub(crate) hidden: usize,
}

/// `float32 [batch, 3, W, W] (W odd)`, with W and H filled in where they are known.
fn describe_want(want: &[Want], window: Option<usize>, hidden: Option<usize>) -> String {
    let mut needs_odd = false;
    let dims: Vec<String> = want
        .iter()
        .map(|w| match w {
            Want::Batch => "batch".to_string(),
            Want::Fixed(n) => n.to_string(),
            Want::Window => window.map_or_else(
                || {
                    needs_odd = true;
                    "W".to_string()
                },
                |w| w.to_string(),
            ),
            Want::Hidden => hidden.map_or_else(|| "H".to_string(), |h| h.to_string()),
        })
        .collect();
    let odd = if needs_odd { " (W odd)" } else { "" };
    format!("float32 [{}]{odd}", dims.join(", "))
}

fn matches(desc: &TensorDesc, want: &[Want], window: Option<usize>, hidden: Option<usize>) -> bool {
    let Some(dims) = desc.dims.as_deref() else {
        return false;
    };
    let fixed = |d: &Dim, n: Option<usize>| matches!((d, n), (Dim::Fixed(a), Some(b)) if *a >= 0 && *a as usize == b);
    desc.ty == "float32"
        && dims.len() == want.len()
        && dims.iter().zip(want).all(|(d, w)| match w {
            Want::Batch => matches!(d, Dim::Dynamic(_)),
            Want::Fixed(n) => fixed(d, Some(*n)),
            Want::Window => fixed(d, window),
            Want::Hidden => fixed(d, hidden),
        })
}

/// Checks a model's inputs and outputs against the policy's interface (any order, exact set)
/// and reads W and H from the shapes; returns every mismatch at once.
pub(crate) fn check_interface(
    inputs: &[TensorDesc],
    outputs: &[TensorDesc],
) -> Result<Interface, Vec<TensorMismatch>> {
    let find = |list: &'_ [TensorDesc], name: &str| list.iter().find(|d| d.name == name).cloned();
    let window = find(inputs, "obs").and_then(|obs| match (obs.fixed(4, 2), obs.fixed(4, 3)) {
        (Some(a), Some(b)) if a == b && a > 0 && a % 2 == 1 => Some(a as usize),
        _ => None,
    });
    let hidden_of = |d: TensorDesc| d.fixed(2, 1).filter(|&h| h > 0).map(|h| h as usize);
    let hidden = find(inputs, "hidden")
        .and_then(hidden_of)
        .or_else(|| find(outputs, "hidden_out").and_then(hidden_of));

    let mut problems = Vec::new();
    for (role, list, spec) in [
        (TensorRole::Input, inputs, &INPUTS),
        (TensorRole::Output, outputs, &OUTPUTS),
    ] {
        for (name, want) in spec.iter() {
            let found = find(list, name);
            if !found
                .as_ref()
                .is_some_and(|d| matches(d, want, window, hidden))
            {
                problems.push(TensorMismatch {
                    role,
                    name: name.to_string(),
                    found: found.map(|d| d.describe()),
                    expected: Some(describe_want(want, window, hidden)),
                });
            }
        }
        for extra in list
            .iter()
            .filter(|d| !spec.iter().any(|(n, _)| *n == d.name))
        {
            problems.push(TensorMismatch {
                role,
                name: extra.name.clone(),
                found: Some(extra.describe()),
                expected: None,
            });
        }
    }
    match (window, hidden) {
        (Some(window), Some(hidden)) if problems.is_empty() => Ok(Interface { window, hidden }),
        _ => Err(problems),
    }
}

/// Checks a metadata entry (`window`, `hidden`) against the value the shapes give; an absent
/// entry is fine (a model not made by export.py), an unparsable one is not.
pub(crate) fn check_metadata(
    path: &Path,
    key: &'static str,
    value: Option<String>,
    from_shapes: usize,
) -> Result<(), PolicyError> {
    match value {
        Some(v) if v.trim().parse::<usize>().ok() != Some(from_shapes) => {
            Err(PolicyError::Metadata {
                path: path.to_path_buf(),
                key,
                value: v,
                from_shapes,
            })
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, dims: &[i64]) -> TensorDesc {
        TensorDesc {
            name: name.to_string(),
            ty: "float32".to_string(),
            dims: Some(
                dims.iter()
                    .map(|&d| {
                        if d < 0 {
                            Dim::Dynamic("batch".to_string())
                        } else {
                            Dim::Fixed(d)
                        }
                    })
                    .collect(),
            ),
        }
    }

    fn good(w: i64, h: i64) -> (Vec<TensorDesc>, Vec<TensorDesc>) {
        (
            vec![
                t("obs", &[-1, 3, w, w]),
                t("scalars", &[-1, 4]),
                t("hidden", &[-1, h]),
            ],
            vec![
                t("logits", &[-1, 5]),
                t("value", &[-1, 1]),
                t("hidden_out", &[-1, h]),
            ],
        )
    }

    fn problems(inputs: &[TensorDesc], outputs: &[TensorDesc]) -> Vec<String> {
        check_interface(inputs, outputs)
            .expect_err("interface should be rejected")
            .iter()
            .map(ToString::to_string)
            .collect()
    }

    #[test]
    fn accepts_the_exported_interface_and_reads_w_and_h() {
        let (i, o) = good(15, 128);
        assert_eq!(
            check_interface(&i, &o),
            Ok(Interface {
                window: 15,
                hidden: 128
            })
        );
        let (i, o) = good(11, 16);
        assert_eq!(
            check_interface(&i, &o),
            Ok(Interface {
                window: 11,
                hidden: 16
            })
        );
    }

    #[test]
    fn accepts_any_order_and_unnamed_batch() {
        let (mut i, mut o) = good(7, 8);
        i.reverse();
        o.rotate_left(1);
        i[0].dims.as_mut().unwrap()[0] = Dim::Dynamic(String::new());
        assert_eq!(
            check_interface(&i, &o),
            Ok(Interface {
                window: 7,
                hidden: 8
            })
        );
    }

    #[test]
    fn reports_wrong_channels_and_scalars_with_expected_shapes() {
        let (mut i, o) = good(11, 16);
        i[0] = t("obs", &[-1, 4, 11, 11]);
        i[1] = t("scalars", &[-1, 3]);
        assert_eq!(
            problems(&i, &o),
            [
                "input `obs`: found float32 [batch, 4, 11, 11], expected float32 [batch, 3, 11, 11]",
                "input `scalars`: found float32 [batch, 3], expected float32 [batch, 4]",
            ]
        );
    }

    #[test]
    fn rejects_even_or_non_square_or_dynamic_window() {
        for dims in [[-1, 3, 10, 10], [-1, 3, 11, 13], [-1, 3, -1, -1]] {
            let (mut i, o) = good(11, 16);
            i[0] = t("obs", &dims);
            let p = problems(&i, &o);
            assert_eq!(p.len(), 1, "{p:?}");
            assert!(p[0].starts_with("input `obs`"), "{p:?}");
            assert!(
                p[0].ends_with("expected float32 [batch, 3, W, W] (W odd)"),
                "{p:?}"
            );
        }
    }

    #[test]
    fn rejects_a_fixed_batch() {
        // The exporter silently fixes the batch when traced with 1 row: such a model must not
        // load, since a fleet runs with any batch.
        let (mut i, o) = good(11, 16);
        i[2] = t("hidden", &[1, 16]);
        assert_eq!(
            problems(&i, &o),
            ["input `hidden`: found float32 [1, 16], expected float32 [batch, 16]"]
        );
    }

    #[test]
    fn hidden_out_must_match_hidden() {
        let (i, mut o) = good(11, 16);
        o[2] = t("hidden_out", &[-1, 32]);
        assert_eq!(
            problems(&i, &o),
            ["output `hidden_out`: found float32 [batch, 32], expected float32 [batch, 16]"]
        );
    }

    #[test]
    fn reports_missing_extra_and_wrongly_typed_tensors() {
        let (mut i, mut o) = good(11, 16);
        i.push(t("mask", &[-1, 5]));
        o.retain(|d| d.name != "value");
        o[0].ty = "float16".to_string();
        assert_eq!(
            problems(&i, &o),
            [
                "input `mask`: found float32 [batch, 5], expected no such input",
                "output `logits`: found float16 [batch, 5], expected float32 [batch, 5]",
                "output `value`: missing, expected float32 [batch, 1]",
            ]
        );
    }

    #[test]
    fn rejects_non_tensors() {
        let (i, mut o) = good(11, 16);
        o[1] = TensorDesc {
            name: "value".into(),
            ty: "Sequence<Tensor<f32>(batch)>".into(),
            dims: None,
        };
        assert_eq!(
            problems(&i, &o),
            ["output `value`: found Sequence<Tensor<f32>(batch)> (not a tensor), expected float32 [batch, 1]"]
        );
    }

    #[test]
    fn all_missing_gives_one_problem_per_tensor() {
        let p = problems(&[], &[]);
        assert_eq!(p.len(), 6, "{p:?}");
        assert_eq!(
            p[0],
            "input `obs`: missing, expected float32 [batch, 3, W, W] (W odd)"
        );
        assert_eq!(p[2], "input `hidden`: missing, expected float32 [batch, H]");
    }

    #[test]
    fn interface_error_names_file_and_every_problem() {
        let (mut i, o) = good(11, 16);
        i[1] = t("scalars", &[-1, 3]);
        let err = PolicyError::Interface {
            path: "models/x.onnx".into(),
            problems: check_interface(&i, &o).unwrap_err(),
        };
        let msg = err.to_string();
        assert!(
            msg.starts_with("policy model models/x.onnx does not have"),
            "{msg}"
        );
        assert!(
            msg.ends_with("input `scalars`: found float32 [batch, 3], expected float32 [batch, 4]"),
            "{msg}"
        );
    }

    #[test]
    fn metadata_must_agree_when_present() {
        let p = Path::new("m.onnx");
        assert!(check_metadata(p, "window", None, 11).is_ok());
        assert!(check_metadata(p, "window", Some("11".into()), 11).is_ok());
        assert!(check_metadata(p, "window", Some(" 11\n".into()), 11).is_ok());
        let err = check_metadata(p, "window", Some("15".into()), 11).unwrap_err();
        assert_eq!(
            err.to_string(),
            "policy model m.onnx: metadata window = \"15\" disagrees with the tensor shapes, which give window = 11"
        );
        assert!(check_metadata(p, "hidden", Some("sixteen".into()), 16).is_err());
    }

    #[test]
    fn describe_prints_dynamic_dims_by_name() {
        let mut d = t("obs", &[-1, 3, 11, 11]);
        d.dims.as_mut().unwrap()[0] = Dim::Dynamic(String::new());
        assert_eq!(d.describe(), "float32 [?, 3, 11, 11]");
        assert_eq!(t("x", &[-1, 2]).describe(), "float32 [batch, 2]");
    }
}
