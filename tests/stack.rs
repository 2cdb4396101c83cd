//! The dependency stack works together: libtorch through tch, Rerun's encoder and
//! decoder, and egui frames built headlessly.

use clmarl::viz::read::Recording;
use tch::{Kind, Tensor};

#[test]
fn tch_forward_backward_has_the_known_gradient() {
    clmarl::train::learn::torch_env::configure(Default::default());
    // y = (w . x)^2 with w = [1,2,3], x = [0.5,-1,2]: w.x = 4.5, y = 20.25,
    // dy/dw = 2 (w.x) x = [4.5, -9, 18].
    let w = Tensor::from_slice(&[1.0f32, 2.0, 3.0]).set_requires_grad(true);
    let x = Tensor::from_slice(&[0.5f32, -1.0, 2.0]);
    let y = (&w * &x).sum(Kind::Float).pow_tensor_scalar(2);
    assert_eq!(y.double_value(&[]), 20.25);
    y.backward();
    let g: Vec<f32> = Vec::try_from(w.grad()).unwrap();
    assert_eq!(g, vec![4.5, -9.0, 18.0]);
    assert_eq!(
        clmarl::train::learn::torch_env::LIBTORCH_VERSION
            .split('+')
            .next(),
        Some("2.13.0")
    );
}

#[test]
fn rerun_rrd_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("stack.rrd");
    {
        let rec = rerun::RecordingStreamBuilder::new("clmarl-stack-test")
            .save(&path)
            .unwrap();
        for step in 0..5i64 {
            rec.set_time_sequence("game_step", step);
            rec.log(
                "battle/allies/0",
                &rerun::Points2D::new([(step as f32, 2.0 * step as f32)]),
            )
            .unwrap();
        }
        rec.set_time_sequence("env_step", 10_000);
        rec.log("curriculum/d_t", &rerun::Scalars::single(6.0))
            .unwrap();
        rec.flush_blocking().unwrap();
    }
    let recording = Recording::open(&path).unwrap();
    assert!(recording.truncated.is_none());
    assert!(recording.application_ids.contains("clmarl-stack-test"));
    let paths = recording.entity_paths();
    assert!(paths.contains("/battle/allies/0"), "{paths:?}");
    assert!(paths.contains("/curriculum/d_t"), "{paths:?}");
    let timelines = recording.timelines();
    assert!(timelines.contains("game_step") && timelines.contains("env_step"));
    let rows = recording.component_rows::<rerun::components::Position2D>(
        "/battle/allies/0",
        "game_step",
        rerun::Points2D::descriptor_positions().component,
    );
    assert_eq!(rows.len(), 5);
    let (t, pos) = &rows[3];
    assert_eq!(*t, 3);
    assert_eq!((pos[0].x(), pos[0].y()), (3.0, 6.0));
    let d = recording.component_rows::<rerun::components::Scalar>(
        "/curriculum/d_t",
        "env_step",
        rerun::Scalars::descriptor_scalars().component,
    );
    assert_eq!(d.len(), 1);
    assert_eq!((d[0].0, d[0].1[0].0.0), (10_000, 6.0));
}

#[test]
fn rerun_reader_rejects_foreign_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not.rrd");
    std::fs::write(&path, b"hello, this is not a recording").unwrap();
    let err = Recording::open(&path).err().unwrap().to_string();
    assert!(err.contains("not a readable Rerun recording"), "{err}");
    let missing = Recording::open(dir.path().join("missing.rrd"))
        .err()
        .unwrap();
    assert!(missing.to_string().contains("cannot open recording"));
}

#[test]
fn egui_frame_builds_headlessly() {
    use egui_kittest::Harness;
    use egui_kittest::kittest::Queryable;
    let mut clicks = 0;
    {
        let mut harness = Harness::new_ui(|ui| {
            ui.label("clmarl");
            if ui.button("Pause").clicked() {
                clicks += 1;
            }
        });
        harness.get_by_label("Pause").click();
        harness.run();
        assert!(harness.query_by_label("clmarl").is_some());
    }
    assert_eq!(clicks, 1);
}
