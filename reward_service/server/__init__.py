"""The process around the app that ``reward-service serve`` starts: uvicorn's connection handling
(:mod:`.connections`), the listen address checked before binding (:mod:`.listen_check`) and
start-up errors reported as one line (:mod:`.startup_errors`)."""
