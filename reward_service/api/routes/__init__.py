"""One router per resource; ``ROUTERS`` is what the app includes."""

from . import embeddings, health, inspector, mineclip, model, rewards, targets, visualize

ROUTERS = (
    rewards.router,
    embeddings.router,
    targets.router,
    mineclip.router,
    model.router,
    visualize.router,
    health.router,
    inspector.router,
)
