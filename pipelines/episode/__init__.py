"""One search episode: its spec and result (`spec`), its resolved settings (`settings`), the one
definition of a step (`stepper`, also the Gymnasium environment's: `pipelines.env`), the runner
(`runner`), the policy interface (`policy`) and the method registry (`registry`; the methods
themselves are `pipelines.methods`), detectors and target names."""
