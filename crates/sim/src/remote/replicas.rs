//! Which replicas a balanced channel may send to: each replica's own
//! `grpc.health.v1.Health/Watch` of the planner service, as gRPC's client-side health
//! checking does. A replica is in the balancer while it reports SERVING. It leaves when it
//! reports anything else (a draining server turns NOT_SERVING before it closes its
//! listener), or when the watch's connection or stream fails; it is watched again after
//! `RETRY_AFTER`, and comes back once it answers SERVING.
//!
//! Without this, tonic's `Channel::balance_list` keeps picking a replica that has gone, and
//! those calls fail at once (`UNAVAILABLE: tcp connect error`): about half of the plans
//! after one of two replicas exited (docs/deployment.md).

use std::time::Duration;

use tokio::sync::mpsc::Sender;
use tonic::transport::channel::Change;
use tonic::transport::{Channel, Endpoint};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use clamp_api::pb::planner_service_server::SERVICE_NAME;

/// The pause before a replica whose watch ended is watched again.
const RETRY_AFTER: Duration = Duration::from_millis(250);

/// A channel balanced over the SERVING ones of `endpoints`. Must be called within a tokio
/// runtime, which runs the balancer and one watch task per replica.
pub(super) fn balanced_by_health(endpoints: Vec<Endpoint>) -> Channel {
    let (channel, changes) = Channel::balance_channel(endpoints.len().max(1));
    for (key, endpoint) in endpoints.into_iter().enumerate() {
        tokio::spawn(watch(key, endpoint, changes.clone()));
    }
    channel
}

/// Inserts replica `key` while its health watch says SERVING and removes it otherwise,
/// until the balanced channel is gone.
async fn watch(key: usize, endpoint: Endpoint, changes: Sender<Change<usize, Endpoint>>) {
    while !changes.is_closed() {
        let serving = watch_once(key, &endpoint, &changes).await;
        if serving && changes.send(Change::Remove(key)).await.is_err() {
            return;
        }
        tokio::time::sleep(RETRY_AFTER).await;
    }
}

/// One watch, on a connection of its own, until the replica stops SERVING or the watch
/// fails. The stream is dropped then: a draining server waits for its open streams, and
/// another server's watch (tonic-health's own) would not end by itself; this server's ends
/// after NOT_SERVING anyway (`service::health_watch`). Returns whether the replica was left
/// inserted.
async fn watch_once(
    key: usize,
    endpoint: &Endpoint,
    changes: &Sender<Change<usize, Endpoint>>,
) -> bool {
    let Ok(connection) = endpoint.connect().await else {
        return false;
    };
    let request = HealthCheckRequest {
        service: SERVICE_NAME.into(),
    };
    let Ok(response) = HealthClient::new(connection).watch(request).await else {
        return false;
    };
    let mut statuses = response.into_inner();
    let mut inserted = false;
    while let Ok(Some(update)) = statuses.message().await {
        if update.status != ServingStatus::Serving as i32 {
            break;
        }
        if !inserted {
            if changes
                .send(Change::Insert(key, endpoint.clone()))
                .await
                .is_err()
            {
                return false;
            }
            inserted = true;
        }
    }
    inserted
}
