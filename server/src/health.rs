//! `grpc.health.v1`: NOT_SERVING until the models are loaded and warmed up, NOT_SERVING again
//! once shutdown begins. The overall status ("") and each service's name move together.

use tokio::sync::watch;
use tonic::server::NamedService;
use tonic_health::ServingStatus;
use tonic_health::pb::health_server::HealthServer;
use tonic_health::server::{HealthReporter, HealthService};

use crate::pb::admin_service_server::AdminServiceServer;
use crate::pb::policy_service_server::PolicyServiceServer;
use crate::service::{AdminSvc, PolicySvc};

/// Health reporting for the server's services.
#[derive(Debug, Clone)]
pub struct Health {
    reporter: HealthReporter,
    serving: watch::Sender<bool>,
}

const SERVICES: [&str; 3] =
    ["", <PolicyServiceServer<PolicySvc> as NamedService>::NAME, <AdminServiceServer<AdminSvc> as NamedService>::NAME];

impl Health {
    /// A reporter (every service NOT_SERVING) and the health service to mount.
    pub async fn new() -> (Self, HealthServer<HealthService>) {
        let reporter = HealthReporter::new();
        let server = HealthServer::new(HealthService::from_health_reporter(reporter.clone()));
        let (serving, _) = watch::channel(false);
        let health = Self { reporter, serving };
        health.set(false).await;
        (health, server)
    }

    /// Sets every service SERVING or NOT_SERVING.
    pub async fn set(&self, serving: bool) {
        let status = if serving { ServingStatus::Serving } else { ServingStatus::NotServing };
        for name in SERVICES {
            self.reporter.set_service_status(name, status).await;
        }
        self.serving.send_replace(serving);
    }

    /// Follows the SERVING state (for `/readyz`).
    pub fn subscribe(&self) -> watch::Receiver<bool> {
        self.serving.subscribe()
    }
}
