"""A plant for the site to connect to: a scenario's simulated plant served on OPC UA
(``cloudapc-market plant serve``). A real site points the site at its own plant's server."""
