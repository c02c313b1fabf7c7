"""One router per resource: health, ingest, coefficients, model, stream, diagnosis."""
