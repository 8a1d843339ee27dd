"""The text side of scoring: vocabularies (:mod:`.vocabulary`), prompt-ensemble features
(:mod:`.features`) and their memory and disk cache (:mod:`.cache`), the default vocabulary's
warm-up progress (:mod:`.warm_up`) and each client's budget of new text encodings
(:mod:`.budget`). Below the engine and the service; knows no HTTP."""
