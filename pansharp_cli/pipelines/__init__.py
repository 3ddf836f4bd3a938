"""One module per job (prepare, train, adapt, infer, score), built on the layers below."""
