//! `diar.v1.AdminService`: operator calls (behind the admin token when one is configured).

use std::sync::Arc;

use tonic::{Request, Response, Status};

use super::{Arrival, Needs, Shared, unary};
use crate::convert;
use crate::pb;
use crate::pb::admin_service_server::AdminService;
use crate::status::ServeError;

/// The AdminService implementation.
#[derive(Debug, Clone)]
pub struct AdminSvc {
    pub(crate) state: Arc<Shared>,
}

impl AdminSvc {
    /// A service over the shared state.
    pub fn new(state: Arc<Shared>) -> Self {
        Self { state }
    }
}

#[tonic::async_trait]
impl AdminService for AdminSvc {
    async fn reload_models(
        &self,
        req: Request<pb::ReloadModelsRequest>,
    ) -> Result<Response<pb::ReloadModelsResponse>, Status> {
        let state = &self.state;
        // A reload runs to completion even if the caller gives up (it is a task of its own).
        let arrival = Arrival { deadline: None, ..Arrival::of(&req) };
        unary(state, "ReloadModels", arrival, Needs::NewWork, async move {
            let st = Arc::clone(state);
            let report = tokio::spawn(async move { st.registry.reload().await })
                .await
                .map_err(|e| ServeError::Internal(format!("reload task failed: {e}")))?;
            Ok(convert::reload_response(&report))
        })
        .await
    }
}
