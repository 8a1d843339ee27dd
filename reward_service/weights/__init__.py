"""The official weights on disk: fetching them (:mod:`.fetch`, with the file host's pages read by
:mod:`.drive_page`) and importing a local copy (:mod:`.importing`). Only ``reward-service weights``
uses this package; the model layer checks a checkpoint's md5 without it."""
