"""A site's end of the link: one exchange tick (`exchange`), link supervision and the Kalman bridge (`supervision`)."""
