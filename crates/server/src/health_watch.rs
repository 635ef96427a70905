//! `grpc.health.v1.Health` with watches that end when the server drains. tonic-health's
//! Watch streams last as long as the service, and the server's graceful shutdown waits for
//! every open stream: one watching client (gRPC client-side health checking, the simulation's
//! balanced back end, a monitor) held every drain for its whole grace (10 s) and then the
//! "giving up" warning. Here a watch delivers the drain's NOT_SERVING and then ends with
//! status OK, so the watcher learns the replica is leaving and the drain is not held.
//! Check is tonic-health's, unchanged.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use tokio_stream::Stream;
use tonic::{Request, Response, Status};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_server::{Health, HealthServer};
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use tonic_health::server::{HealthReporter, HealthService};

type Drain = Pin<Box<dyn Future<Output = ()> + Send>>;

/// The health service over `reporter`'s statuses; `drain()` makes the future that
/// completes when the drain begins (after the statuses turned NOT_SERVING).
pub(crate) fn service(
    reporter: HealthReporter,
    drain: impl Fn() -> Drain + Send + Sync + 'static,
) -> HealthServer<DrainingHealth> {
    HealthServer::new(DrainingHealth {
        inner: HealthService::from_health_reporter(reporter),
        drain: Box::new(drain),
    })
}

pub(crate) struct DrainingHealth {
    inner: HealthService,
    drain: Box<dyn Fn() -> Drain + Send + Sync>,
}

#[tonic::async_trait]
impl Health for DrainingHealth {
    async fn check(
        &self,
        request: Request<HealthCheckRequest>,
    ) -> Result<Response<HealthCheckResponse>, Status> {
        self.inner.check(request).await
    }

    type WatchStream = UntilDrained<<HealthService as Health>::WatchStream>;

    async fn watch(
        &self,
        request: Request<HealthCheckRequest>,
    ) -> Result<Response<Self::WatchStream>, Status> {
        let statuses = self.inner.watch(request).await?.into_inner();
        Ok(Response::new(UntilDrained {
            statuses,
            drain: Some((self.drain)()),
            last_sent: None,
        }))
    }
}

/// A watch's statuses until the drain has begun and the last one sent is not SERVING (a
/// watch opened while draining gets its NOT_SERVING first, too).
pub(crate) struct UntilDrained<S> {
    statuses: S,
    /// `None` once the drain has begun.
    drain: Option<Drain>,
    /// Whether the last status sent was SERVING; `None` before the first.
    last_sent: Option<bool>,
}

impl<S> UntilDrained<S> {
    fn done(&self) -> bool {
        self.drain.is_none() && self.last_sent == Some(false)
    }
}

impl<S> Stream for UntilDrained<S>
where
    S: Stream<Item = Result<HealthCheckResponse, Status>> + Unpin,
{
    type Item = Result<HealthCheckResponse, Status>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        if let Some(drain) = self.drain.as_mut()
            && drain.as_mut().poll(cx).is_ready()
        {
            self.drain = None;
        }
        if self.done() {
            return Poll::Ready(None);
        }
        let next = Pin::new(&mut self.statuses).poll_next(cx);
        // Once draining, this NOT_SERVING goes out and the next poll ends the stream.
        if let Poll::Ready(Some(Ok(response))) = &next {
            self.last_sent = Some(response.status == ServingStatus::Serving as i32);
        }
        next
    }
}

#[cfg(test)]
mod tests {
    use tokio::sync::watch;
    use tokio_stream::StreamExt;
    use tokio_stream::wrappers::WatchStream;

    use super::*;

    fn watching(
        status: watch::Receiver<ServingStatus>,
        drain: Drain,
    ) -> UntilDrained<impl Stream<Item = Result<HealthCheckResponse, Status>> + Unpin> {
        let statuses = WatchStream::new(status).map(|status| {
            Ok(HealthCheckResponse {
                status: status as i32,
            })
        });
        UntilDrained {
            statuses,
            drain: Some(drain),
            last_sent: None,
        }
    }

    async fn next_status(
        stream: &mut (impl Stream<Item = Result<HealthCheckResponse, Status>> + Unpin),
    ) -> Option<i32> {
        stream.next().await.map(|item| item.unwrap().status)
    }

    /// A watch that has sent SERVING, the sender of its statuses, and its drain's trigger.
    async fn serving_watch() -> (
        watch::Sender<ServingStatus>,
        tokio::sync::oneshot::Sender<()>,
        UntilDrained<impl Stream<Item = Result<HealthCheckResponse, Status>> + Unpin>,
    ) {
        let (status, _) = watch::channel(ServingStatus::Serving);
        let (drain_tx, drain_rx) = tokio::sync::oneshot::channel::<()>();
        let mut stream = watching(
            status.subscribe(),
            Box::pin(async { drain_rx.await.unwrap() }),
        );
        assert_eq!(
            next_status(&mut stream).await,
            Some(ServingStatus::Serving as i32)
        );
        (status, drain_tx, stream)
    }

    #[tokio::test]
    async fn a_serving_watch_ends_after_the_drains_not_serving() {
        let (status, drain_tx, mut stream) = serving_watch().await;
        status.send(ServingStatus::NotServing).unwrap();
        drain_tx.send(()).unwrap();
        assert_eq!(
            next_status(&mut stream).await,
            Some(ServingStatus::NotServing as i32)
        );
        assert_eq!(next_status(&mut stream).await, None);
    }

    #[tokio::test]
    async fn a_watch_already_waiting_when_the_drain_begins_ends_after_not_serving() {
        let (status, drain_tx, mut stream) = serving_watch().await;
        // The rest of the stream, read by a task already waiting for its next status.
        let rest = tokio::spawn(async move {
            let mut seen = Vec::new();
            while let Some(status) = next_status(&mut stream).await {
                seen.push(status);
            }
            seen
        });
        tokio::task::yield_now().await;
        drain_tx.send(()).unwrap();
        tokio::task::yield_now().await;
        status.send(ServingStatus::NotServing).unwrap();
        assert_eq!(rest.await.unwrap(), [ServingStatus::NotServing as i32]);
    }

    #[tokio::test]
    async fn a_watch_opened_while_draining_gets_not_serving_first() {
        let (status, _) = watch::channel(ServingStatus::NotServing);
        let mut stream = watching(status.subscribe(), Box::pin(std::future::ready(())));
        assert_eq!(
            next_status(&mut stream).await,
            Some(ServingStatus::NotServing as i32)
        );
        assert_eq!(next_status(&mut stream).await, None);
    }

    #[tokio::test]
    async fn without_a_drain_a_not_serving_watch_goes_on() {
        let (status, _) = watch::channel(ServingStatus::NotServing);
        let mut stream = watching(status.subscribe(), Box::pin(std::future::pending()));
        assert_eq!(
            next_status(&mut stream).await,
            Some(ServingStatus::NotServing as i32)
        );
        status.send(ServingStatus::Serving).unwrap();
        assert_eq!(
            next_status(&mut stream).await,
            Some(ServingStatus::Serving as i32)
        );
    }
}
