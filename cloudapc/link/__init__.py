"""The link between a site and the cloud: its keys (an operator's authority, a certificate per
site and for the cloud), its messages (one a sample each way, numbered) and the channel (one
outbound WebSocket over TLS 1.3 from the site, both sides authenticated). docs/deployment.md."""
