"""Where and how jobs run: plan (configs -> validated, hashed jobs in populations), execute (one population
part -> streamed agent results, with no MLflow inside), backends (in this process, or local worker processes)."""
