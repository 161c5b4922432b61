//! `mavarm model eval` / `mavarm model urdf` from the shell.

use crate::common::mavarm;

fn eval(args: &[&str]) -> serde_json::Value {
    let mut a = vec!["model", "eval", "--json"];
    a.extend_from_slice(args);
    let (code, out, err) = mavarm(&a);
    assert_eq!(code, 0, "{err}");
    serde_json::from_str(&out).expect("one JSON object")
}

fn vecf(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
#[allow(clippy::needless_range_loop)] // matrix indices read clearer here
fn eval_prints_consistent_terms() {
    let q = [0.5, 1.0, 1.5, 0.3, 2.0, -0.4];
    let qs = |q: &[f64]| {
        q.iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(",")
    };
    let v = eval(&["--arm", "bravo7", "--q", &qs(&q)]);
    let p = vecf(&v["ee_position"]);
    assert!(
        (p[0] - 0.2340412112).abs() < 1e-9 && (p[2] + 0.09852675866).abs() < 1e-9,
        "{p:?}"
    );
    let jac = v["jacobian"].as_array().unwrap();
    assert_eq!(jac.len(), 6);
    let m = v["mass_matrix"].as_array().unwrap();
    assert_eq!(m.len(), 6);
    for i in 0..6 {
        for k in 0..6 {
            let a = m[i][k].as_f64().unwrap();
            let b = m[k][i].as_f64().unwrap();
            assert!((a - b).abs() < 1e-12, "M not symmetric at {i},{k}");
        }
        assert!(m[i][i].as_f64().unwrap() > 0.0);
    }
    // with q̇ = q̈ = 0 the inverse dynamics is the restoring term
    let g = vecf(&v["gravity"]);
    let tau = vecf(&v["tau"]);
    for (a, b) in g.iter().zip(&tau) {
        assert!((a - b).abs() < 1e-9, "{g:?} vs {tau:?}");
    }
    // the linear Jacobian rows against a finite difference of the printed positions
    let h = 1e-6;
    for c in 0..6 {
        let mut q2 = q;
        q2[c] += h;
        let p2 = vecf(&eval(&["--arm", "bravo7", "--q", &qs(&q2)])["ee_position"]);
        for r in 0..3 {
            let fd = (p2[r] - p[r]) / h;
            let j = jac[r][c].as_f64().unwrap();
            assert!(
                (fd - j).abs() < 1e-5,
                "J[{r}][{c}] = {j}, finite difference {fd}"
            );
        }
    }
}

#[test]
fn hydrodynamics_can_be_switched_off() {
    let wet = eval(&["--arm", "alpha5", "--q", "0.5,1,1.5,0.3"]);
    let dry = eval(&["--arm", "alpha5", "--q", "0.5,1,1.5,0.3", "--no-hydro"]);
    let (gw, gd) = (vecf(&wet["gravity"]), vecf(&dry["gravity"]));
    // buoyancy carries part of the weight: the shoulder's restoring torque shrinks in water
    assert!(
        gw[1].abs() < gd[1].abs() && gw[1].abs() > 0.1 * gd[1].abs(),
        "{gw:?} vs {gd:?}"
    );
    let (mw, md) = (&wet["mass_matrix"], &dry["mass_matrix"]);
    assert!(
        mw[1][1].as_f64().unwrap() > md[1][1].as_f64().unwrap(),
        "added mass adds inertia"
    );
    // an explicit gravity vector is used as given
    let zero_g = eval(&[
        "--arm",
        "alpha5",
        "--q",
        "0.5,1,1.5,0.3",
        "--gravity",
        "0,0,0",
        "--no-hydro",
    ]);
    assert!(vecf(&zero_g["gravity"]).iter().all(|x| x.abs() < 1e-12));
}

#[test]
fn bad_input_is_refused_clearly() {
    let (code, _, err) = mavarm(&["model", "eval", "--arm", "alpha5", "--q", "1,2"]);
    assert_eq!(code, 2);
    assert!(
        err.contains("4 joints") && err.contains("E, D, C, B"),
        "{err}"
    );
    let (code, _, err) = mavarm(&["model", "eval", "--arm", "alpha5", "--q", "1,x,3,4"]);
    assert_eq!(code, 2);
    assert!(err.contains("\"x\""), "{err}");
    let (code, _, err) = mavarm(&["model", "eval", "--arm", "nosucharm", "--q", "1"]);
    assert_eq!(code, 2);
    assert!(err.contains("nosucharm"), "{err}");
}

#[test]
fn urdf_has_every_joint_with_limits_and_inertials() {
    let (code, out, err) = mavarm(&["model", "urdf", "--arm", "bravo7"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.starts_with("<?xml"));
    for j in ["G", "F", "E", "D", "C", "B"] {
        assert!(
            out.contains(&format!("<joint name=\"{j}\"")),
            "joint {j} missing"
        );
    }
    assert_eq!(out.matches("<inertial>").count(), 6);
    assert!(
        out.contains("upper=\"3.2"),
        "F/E/C limits [0, 3.2] expected"
    );
    assert!(out.trim_end().ends_with("</robot>"));
}
