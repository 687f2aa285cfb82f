//! ReloadModels under traffic: a new version swaps in atomically (running episodes keep theirs),
//! a corrupt bundle is refused and the old version keeps serving, removed bundles go away.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use diar_server::pb;
use diar_server::pb::model_reload::Outcome;

use super::harness::{OBS, TestServer, act, edit_manifest, start_episode, write_tiny};

fn outcome_of(r: &pb::ReloadModelsResponse, name: &str) -> pb::ModelReload {
    r.results.iter().find(|m| m.name == name).cloned().unwrap_or_else(|| panic!("{name} missing from {r:?}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_under_traffic() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let mut admin = server.admin().await;
    let old_episode = start_episode(&mut c, 0, Default::default()).await;

    // Traffic on the old episode (and fresh episodes) for the whole test.
    let stop = Arc::new(AtomicBool::new(false));
    let traffic = {
        let (mut c, id, stop) = (c.clone(), old_episode.clone(), Arc::clone(&stop));
        tokio::spawn(async move {
            let mut versions = Vec::new();
            for i in 0..2000 {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let r = act(&mut c, &id, &OBS).await.expect("traffic step");
                versions.push(r.model_version);
                if i % 10 == 0 {
                    let fresh = start_episode(&mut c, i, Default::default()).await;
                    act(&mut c, &fresh, &OBS).await.expect("fresh episode step");
                    c.end_episode(pb::EndEpisodeRequest { episode_id: fresh }).await.expect("end");
                }
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
            versions
        })
    };

    let r = admin.reload_models(pb::ReloadModelsRequest {}).await.unwrap().into_inner();
    assert_eq!(outcome_of(&r, "tiny").outcome(), Outcome::Unchanged);

    // A new version, staged in a hidden directory and renamed into place.
    let staged = server.models.join(".tiny.new");
    write_tiny(&staged, "tiny", 8);
    edit_manifest(&staged, |m| m["version"] = "2.0.0".into());
    std::fs::rename(server.models.join("tiny"), server.models.join(".tiny.old")).unwrap();
    std::fs::rename(&staged, server.models.join("tiny")).unwrap();
    // And a second model.
    write_tiny(&server.models.join("other"), "other", 9);
    let r = admin.reload_models(pb::ReloadModelsRequest {}).await.unwrap().into_inner();
    let tiny = outcome_of(&r, "tiny");
    assert_eq!(
        (tiny.outcome(), tiny.version.as_str(), tiny.previous_version.as_str()),
        (Outcome::Loaded, "2.0.0", "0.0.0-random")
    );
    assert_eq!(outcome_of(&r, "other").outcome(), Outcome::Loaded);
    assert_eq!(r.default_model, "tiny");
    let new_episode = c.start_episode(pb::StartEpisodeRequest::default()).await.unwrap().into_inner();
    assert_eq!(new_episode.model.unwrap().version, "2.0.0");
    assert_eq!(act(&mut c, &old_episode, &OBS).await.unwrap().model_version, "0.0.0-random", "pinned to its version");
    assert_eq!(act(&mut c, &new_episode.episode_id, &OBS).await.unwrap().model_version, "2.0.0");

    // A corrupt bundle is refused; 2.0.0 keeps serving.
    let q = server.models.join("tiny/q.safetensors");
    let bytes = std::fs::read(&q).unwrap();
    std::fs::write(&q, &bytes[..bytes.len() / 2]).unwrap();
    edit_manifest(&server.models.join("tiny"), |m| m["version"] = "3.0.0-broken".into());
    let r = admin.reload_models(pb::ReloadModelsRequest {}).await.unwrap().into_inner();
    let tiny = outcome_of(&r, "tiny");
    assert_eq!(tiny.outcome(), Outcome::Failed);
    assert!(tiny.error.contains("q.safetensors"), "{}", tiny.error);
    assert_eq!(tiny.version, "2.0.0", "the old version still serves");
    let info = c.get_model(pb::GetModelRequest { name: "tiny".into() }).await.unwrap().into_inner();
    assert_eq!(info.version, "2.0.0");
    let e = start_episode(&mut c, 1, Default::default()).await;
    assert_eq!(act(&mut c, &e, &OBS).await.unwrap().model_version, "2.0.0");

    // A removed bundle stops serving new episodes; its running episodes go on.
    let on_other =
        c.start_episode(pb::StartEpisodeRequest { model: "other".into(), ..Default::default() }).await.unwrap();
    let on_other = on_other.into_inner().episode_id;
    std::fs::remove_dir_all(server.models.join("other")).unwrap();
    let r = admin.reload_models(pb::ReloadModelsRequest {}).await.unwrap().into_inner();
    assert_eq!(outcome_of(&r, "other").outcome(), Outcome::Removed);
    let gone = c.start_episode(pb::StartEpisodeRequest { model: "other".into(), ..Default::default() }).await;
    assert_eq!(gone.unwrap_err().code(), tonic::Code::NotFound);
    act(&mut c, &on_other, &OBS).await.unwrap();

    stop.store(true, Ordering::Relaxed);
    let versions = traffic.await.unwrap();
    assert!(!versions.is_empty());
    assert!(versions.iter().all(|v| v == "0.0.0-random"), "the old episode never changed version");
    let (_, text) = server.http_get("/metrics").await;
    assert!(text.contains("diar_model_info{name=\"tiny\",version=\"2.0.0\"} 1"), "{text}");
    assert!(text.contains("diar_model_info{name=\"tiny\",version=\"0.0.0-random\"} 0"), "{text}");
}
