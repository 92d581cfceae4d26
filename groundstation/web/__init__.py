"""The web view of `groundstation web`: what the page shows (view), a recording replayed
(replay), the HTTP server (server) and the page itself (static/, package data)."""
