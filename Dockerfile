# One image for every walkweigh service (compose.yaml picks the command).
FROM python:3.11-slim
WORKDIR /app
COPY pyproject.toml README.md ./
COPY shared ./shared
COPY services ./services
RUN pip install --no-cache-dir .
# Serial devices are group dialout on Debian.
RUN useradd --system --groups dialout --create-home walkweigh && mkdir -p /data && chown walkweigh /data
USER walkweigh
VOLUME ["/data"]
ENTRYPOINT ["walkweigh"]
CMD ["--help"]
