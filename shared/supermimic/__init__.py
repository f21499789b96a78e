"""Super-Mimic shared package: contracts, codecs, the HTTP client helper, service plumbing and geometry."""
