"""Services behind the routes: events, blob store, pipeline bridge, captures, live frames, jobs, demo."""
